"""choreography: from a show source to a compiled, checked show.

Owns the show source model (`source`), formation shapes (`formations`:
outline shapes keep their slots as far apart as the outline allows),
drone-to-slot assignment (`assignment`), jerk-limited trajectory primitives
(`trajectories`), minimum-jerk splines and their timing (`splines`,
`timing`), formation motions (`motions`) and transitions through `via`
points (`waypoints`), designer-shaped transitions (`transitions`: staggered
departures, kept mappings, fly-through joins), the exact and bounded
separation checks (`separation`), limit
measurements (`validation`), the compiler (`compile`), light effects
(`effects`), music and cues (`music`), the compiled show file and its reader
(`showfile`), the Skybrush interchange (`skybrush`: `.skyc` and `.skyb` in
and out, the LED bytecode), and the `compile`, `inspect`, `export-csv`,
`export-skyc` and `export-skyb` commands. Nothing here runs in real time.

Public names are loaded lazily so that `choreography.showfile`, which the
emulator and the ground station import, does not pull in the compiler's
dependencies (ruckig).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ShowError": "errors", "ShowSourceError": "errors", "InfeasibleShowError": "errors",
    "SeparationError": "errors", "ShowFileError": "errors",
    "ShowSource": "source", "parse_show": "source",
    "shape_points": "formations", "closest_pair": "formations",
    "assign_slots": "assignment", "assign_with_parking": "assignment", "capt_condition": "assignment",
    "plan_progress": "trajectories", "plan_point_to_point": "trajectories", "TransitionTooShort": "trajectories",
    "check_lines": "separation", "check_static": "separation", "check_sampled": "separation",
    "check_pieces": "separation", "check_staggered_lines": "separation",
    "measure_dynamics": "validation",
    "compile_show": "compile",
    "Show": "showfile", "read_show": "showfile", "write_show": "showfile",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
