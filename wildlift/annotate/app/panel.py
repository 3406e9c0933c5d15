"""The box tool's words: the choices its controls offer, its command-palette hotkeys, the
legend and the help, and how a history value is shown."""

from __future__ import annotations

from typing import Any

import orjson

from wildlift.annotate.app.scene import (
    ACCEPTED_RGB,
    AUTO_RGB,
    EDITED_RGB,
    FRONT_RGB,
    INTERPOLATED_RGB,
    REJECTED_RGB,
    TOP_RGB,
)

SNAP_METHODS = ("ransac", "percentile", "track")
MERGE_CHOICES = ("refuse the merge", "this track's box joins", "the other track's box joins")
"""*Where both have a box*: what a merge does at a frame where both tracks have a box."""
EDITED_SOURCES = ("edited", "copied", "snapped", "proportions", "propagated")

HOTKEYS: tuple[tuple[str, str, str, str], ...] = (
    ("Go to the next frame", "N", "next_frame", "Next frame"),
    ("Go to the previous frame", "B", "previous_frame", "Previous frame"),
    ("Play or pause", "P", "toggle_play", "Play"),
    ("Go to the next box to check", "C", "next_to_check", "Next box to check"),
    ("Make this frame a full keyframe", "K", "keyframe_full", "Keyframe (full)"),
    ("Interpolate back to the previous full keyframe", "I", "interpolate", "Interpolate"),
    ("Accept the selected box", "Y", "accept", "Accept"),
    ("Reject the selected box", "X", "reject", "Reject"),
    ("Stand the box on the ground", "G", "snap", "Snap to ground"),
    ("Undo my last edit, with a compensating event", "U", "undo", "Undo my last edit"),
    ("Show the selected box's history", "H", "show_history", "History"),
)
"""(command label, hotkey, session method, the GUI control it stands for) of the
command-palette commands; their labels differ from the buttons' so that a label names one
element."""

LEGEND = f"""**Legend**

- <span style="color:rgb{FRONT_RGB}">orange</span> edges: the front face;
  <span style="color:rgb{TOP_RGB}">blue</span>: the top face (an edge of both is orange)
- other edges: <span style="color:rgb{AUTO_RGB}">grey</span> automatic fit,
  <span style="color:rgb{EDITED_RGB}">magenta</span> set by a person or a tool
  (edited, copied, snapped, proportions, propagated),
  <span style="color:rgb{INTERPOLATED_RGB}">light grey, dashed</span> interpolated
  between two full keyframes (front and top lighter too)
- thickness: full keyframe 5 px, semantic keyframe 4 px, other boxes 2 px; keyframes
  have a more opaque fill
- fill: <span style="color:rgb{ACCEPTED_RGB}">green</span> accepted,
  <span style="color:rgb{REJECTED_RGB}">red</span> rejected, grey not reviewed
- label `track N · source`; the selected animal's points are bright, the others dimmed;
  thin coloured lines are the tracks' trajectories (the selected one white)
"""

HELP = """**Help**

Every action is an event in the store with the track version you saw; if someone else
changed the track first the edit is refused ("Edit refused") and the view refreshes.

- **Frame**: slider *Frame* picks a sampled frame; *Play* steps through them;
  *Previous frame* / *Next frame*; *Next box to check* goes to the automatic box the fit
  trusts least (`boxes.confidence`) that nobody has reviewed yet, in any track.
- **Track**: dropdown *Track* selects a track (or click a box); *Selected* shows its box
  here (source, keyframe, review, stream version).
- **Gizmo** on the selected box: drag to move or turn it; one *BoxSet* is written when
  you let go.
- **Box**: *Length*, *Width*, *Height* + *Set dimensions* (with *Whole track* on, the
  default, every box of the track takes the new size); *Front face*, *Top face*,
  *Left face* + *Label faces* (right-handed: left = top x front); *Keyframe (full)*,
  *Keyframe (semantic)*, *Unset keyframe*; *Interpolate* makes this frame a full
  keyframe so the frames back to the previous full keyframe interpolate; *Copy from
  previous* / *Copy from next* copy the neighbouring box; *Snap method* + *Snap to
  ground*; *Species proportions* (l : w : h of the species, same scale); *Propagate dims
  and orientation* to every frame of the track; *Accept* / *Reject*.
- **Tracks**: *Other track* + *Merge* joins that track into this one; where both have a
  box in a frame (two animals, unless one is rejected) the merge is refused unless
  *Where both have a box* says whose box joins (the other box stays on the other
  track); *Split here* makes this frame onwards a new track (its number is in the notice).
- *Undo my last edit* appends the compensating event (the old box, keyframe mode, face
  labels or verdict), never deletes; merges, splits and edits that made something new
  cannot be undone this way, and an edit someone else has built on is refused.
- *History* lists every event that touched the selected box.
- *Note* + *Add note* writes a note about this track and frame.

**Keyboard** (viser commands; Ctrl/Cmd+K opens the command palette): N next frame,
B previous frame, P play/pause, C next box to check, K keyframe (full), I interpolate,
Y accept, X reject, G snap to ground, U undo my last edit, H history. W A S D Q E, space
and the arrows move the camera (viser).
"""


def short(value: Any) -> str:
    """A compact one-line rendering of a history ``before``/``after`` JSON value."""
    if value is None:
        return "—"
    data = orjson.loads(value) if isinstance(value, str) else value

    def rounded(v: Any) -> Any:
        if isinstance(v, float):
            return round(v, 3)
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    return orjson.dumps(rounded(data)).decode().replace("|", "/")
