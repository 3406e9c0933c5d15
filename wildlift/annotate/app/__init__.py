"""The box tool (docs/architecture.md §7.5): a viser app whose state lives in events, not
in widgets.

`AnnotationApp` serves one video. Every client (browser tab) gets a `ClientSession` with
its own scene and GUI; every GUI action is a method of the session (``set_frame``,
``select_track``, ``drag_end``, ``keyframe("full")``, ...), and every edit calls a
`wildlift.annotate.service` command with the track stream version the client last saw.
After an edit the views are read again and every client is redrawn from them; a stale
version (someone else edited the track first) raises the store's `ConcurrencyError`,
which the session turns into an "Edit refused" notification and a refresh, writing
nothing. A background thread ingests the inbox and polls the log's head every 0.5 s, so
appends by other processes reach every client too.

Give it a held `wildlift.session.Session` (``wildlift annotate`` does: `Session.hold`):
every service call then runs on the held store instead of opening it.

Scene (per client, names under the session's ``root``): ``/points`` (the frame's
pointmap from its depth artifact at model resolution, finite and conf >= 1, evenly
downsampled to at most ``max_points``, coloured from the video frame through
`Cut3rLayout.source_pixels`, the selected animal's mask highlighted and the rest dimmed),
``/boxes/t<N>`` (each box of the frame: 12 edges, a faint clickable fill and the label
``track N · <source>``), ``/gizmo`` (transform controls on the selected box),
``/camera`` (the frame's frustum with its image) and ``/trajectories`` (each track's
centres over the video). Everything is re-centred on the first frame's camera centre
(`AnnotationApp.origin`; the same offset for points, boxes, gizmo, frustum and
trajectories) and the points are sent as float32: viser's default float16 would quantise
coordinates far from the origin.

Edges (the legend is also in the GUI): the four edges of the front face orange, of the
top face blue (an edge of both is orange), the others by provenance: grey for the
automatic fit, magenta for an explicit edit (edited, copied, snapped, proportions,
propagated), light grey and dashed for interpolated boxes (whose front and top edges are
lighter too). Full keyframes are drawn 5 px thick, semantic keyframes 4 px, other boxes
2 px, and keyframes have a more opaque fill; the fill is green when accepted, red when
rejected.

Keyboard: viser 1.1.1 has no raw key events, but it has command-palette commands with
hotkeys (``gui.add_command(label, hotkey=...)``, Ctrl/Cmd+K opens the palette); each
browser client gets them (`HOTKEYS`). W A S D Q E, space and the arrows are left to
viser's camera. Checked in headless Chromium: N on the canvas goes to the next frame,
and typing "n" into the *Note* field does not (the client binds hotkeys with Mantine's
``useHotkeys``, which ignores inputs).

Frame switches: each frame's points, colours and frustum image are cached (LRU of
``cache_frames``); a switch re-sends the cloud with that frame's highlight, the frame's
boxes, the gizmo and the frustum. `benchmarks/app_bench.py` measures it with 100,000
points on a 2-core CPU machine (BENCHMARKS.md, "app"): about 15 ms to a cached frame and
45-60 ms to a frame shown for the first time (depth artifact, unprojection, video
decode); the target is 150 ms.
"""

from wildlift.annotate.app.client import ClientSession as ClientSession
from wildlift.annotate.app.panel import MERGE_CHOICES as MERGE_CHOICES
from wildlift.annotate.app.scene import DASHES as DASHES
from wildlift.annotate.app.server import AnnotationApp as AnnotationApp
from wildlift.annotate.app.server import check_video as check_video
