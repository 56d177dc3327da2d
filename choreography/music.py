"""Music and cues of a show source: `[music] file, offset`, `[[cue]] name, at`, and `at = "cue:name"`.

The audio file travels inside the compiled show (`showfile.Music`), so the
preview, the ground station and a `.skyc` export all play the same bytes.
`offset` is the show time at which the file's first sample plays (negative:
the show starts that far into the music), the same meaning as Skybrush's
`media.audio.startTime`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .showfile.model import Cue, Music

MEDIA_TYPES = {".mp3": "audio/mpeg", ".wav": "audio/wav", ".ogg": "audio/ogg", ".oga": "audio/ogg",
               ".m4a": "audio/mp4", ".aac": "audio/aac", ".flac": "audio/flac", ".opus": "audio/ogg"}
"""Audio file types a browser plays, by extension."""
MAX_AUDIO_BYTES = 200 * 1024 * 1024
CUE_PREFIX = "cue:"


@dataclass(frozen=True)
class CueSheet:
    """The cues of a source, in file order."""

    cues: tuple[Cue, ...] = ()

    def time_of(self, name: str) -> float | None:
        """Show time of a cue, or None when there is no such cue."""
        for c in self.cues:
            if c.name == name:
                return c.t_s
        return None


def read_music(top, base_dir: Path) -> Music | None:
    """Parse the optional `[music]` table and load the audio file.

    Args:
        top: the source reader of the whole document (`choreography.source`).
        base_dir: directory the file name is relative to.

    Returns:
        The music, or None when the source has no `[music]` table.
    """
    r = top.table("music", None)
    if r is None:
        return None
    name = r.string("file")
    offset = r.number("offset", 0.0, unit="s")
    suffix = Path(name).suffix.lower()
    if suffix not in MEDIA_TYPES:
        r.fail("file", f"expected an audio file ({', '.join(sorted(MEDIA_TYPES))}), got {name!r}")
    path = base_dir / name
    try:
        size = path.stat().st_size
        if size > MAX_AUDIO_BYTES:
            r.fail("file", f"{name!r} is {size / 1e6:.0f} MB; at most {MAX_AUDIO_BYTES / 1e6:.0f} MB")
        data = path.read_bytes()
    except OSError as exc:
        r.fail("file", f"cannot read {str(path)!r}: {exc.strerror or exc}")
    if not data:
        r.fail("file", f"{name!r} is empty")
    r.finish()
    return Music(Path(name).name, offset, data, MEDIA_TYPES[suffix])


def read_cues(top, reader_class) -> CueSheet:
    """Parse the optional `[[cue]]` tables.

    Args:
        top: the source reader of the whole document.
        reader_class: the source's table reader class (to read each cue table).

    Returns:
        The cue sheet.
    """
    raw = top.raw("cue", [])
    if not isinstance(raw, list):
        top.fail("cue", "expected [[cue]] tables")
    cues = []
    seen: dict[str, int] = {}
    for i, d in enumerate(raw):
        r = reader_class(d, f"cue[{i + 1}]", top.file, top.locator)
        name = r.string("name")
        if not name or name.startswith(CUE_PREFIX) or ":" in name:
            r.fail("name", f"expected a name without ':', got {name!r}")
        if name in seen:
            r.fail("name", f"cue {name!r} is already defined by cue[{seen[name] + 1}]")
        seen[name] = i
        at = r.number("at", ge=0.0, unit="s")
        r.finish()
        cues.append(Cue(name, at))
    return CueSheet(tuple(cues))


def read_at(r, cues: CueSheet) -> float:
    """A formation's `at`: seconds, or `"cue:name"` for a cue's time.

    Args:
        r: the formation's source reader.
        cues: the source's cues.

    Returns:
        Show time, s (> 0).
    """
    value = r.raw("at")
    if isinstance(value, str):
        if not value.startswith(CUE_PREFIX):
            r.fail("at", f"expected a number of seconds or \"cue:NAME\", got {value!r}")
        name = value[len(CUE_PREFIX):]
        t = cues.time_of(name)
        if t is None:
            known = ", ".join(c.name for c in cues.cues) or "none defined"
            r.fail("at", f"no cue named {name!r} (cues: {known})")
        if not t > 0 or not math.isfinite(t):
            r.fail("at", f"cue {name!r} is at {t:g} s; a formation needs a time > 0")
        return float(t)
    return r.number("at", gt=0.0, unit="s")
