<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <task>
      <name>DJI_0068</name>
      <size>300</size>
      <mode>interpolation</mode>
      <overlap>0</overlap>
      <start_frame>0</start_frame>
      <stop_frame>299</stop_frame>
      <frame_filter></frame_filter>
      <labels>
        <label>
          <name>zebra</name>
          <type>rectangle</type>
          <attributes>
            <attribute>
              <name>manual</name>
              <mutable>True</mutable>
              <input_type>checkbox</input_type>
              <default_value>false</default_value>
              <values>false</values>
            </attribute>
          </attributes>
        </label>
      </labels>
      <original_size>
        <width>5472</width>
        <height>3078</height>
      </original_size>
      <source>DJI_0068.MP4</source>
    </task>
  </meta>
  <track id="1" label="zebra" source="manual">
    <box frame="0" outside="0" occluded="0" keyframe="1" xtl="2011.00" ytl="1883.00" xbr="2133.50" ybr="1978.00" z_order="0">
      <attribute name="manual">true</attribute>
    </box>
    <box frame="10" outside="0" occluded="0" keyframe="1" xtl="2012.00" ytl="1882.00" xbr="2134.00" ybr="1978.00" z_order="0">
      <attribute name="manual">false</attribute>
    </box>
    <box frame="20" outside="1" occluded="0" keyframe="1" xtl="2012.00" ytl="1882.00" xbr="2134.00" ybr="1978.00" z_order="0">
      <attribute name="manual">false</attribute>
    </box>
    <box frame="40" outside="0" occluded="0" keyframe="1" xtl="2013.25" ytl="1882.00" xbr="2135.00" ybr="1977.00" z_order="0">
      <attribute name="manual">false</attribute>
    </box>
  </track>
  <track id="2" label="zebra" source="auto">
    <box frame="10" outside="0" occluded="0" keyframe="1" xtl="2513.00" ytl="1921.00" xbr="2615.00" ybr="1991.00" z_order="0">
      <attribute name="manual">false</attribute>
    </box>
  </track>
</annotations>
