"""The Skybrush compiled show (`.skyc`): a zip archive of `show.json` and the files it references.

The layout is the one skybrush.js (`packages/show-format/src/types.ts`,
`compiled.ts`, `trajectory.ts`, `lights.ts`) reads and Skybrush Studio
writes; key by key in `docs/skybrush.md`. In short:

- `show.json`: ``{"version": 1, "meta": {"title", ...}, "environment":
  {"type", "location": {"origin": [lat, lon, amsl?], "orientation": deg}},
  "media": {"audio": {"data", "mediaType", "startTime"}}, "settings":
  {"cues": {"version": 1, "items": [{"name", "time"}]}, "geofence":
  {"version": 1, "polygons": [{"isInclusion", "points"}], "action"},
  "validation": {"minDistance", "maxVelocityXY", "maxVelocityZ",
  "maxVelocityZUp", "maxAltitude"}}, "swarm": {"drones": [{"type",
  "settings": {"home", "trajectory", "lights", "yawControl", "pyro"}}]}}``.
- Any value may be ``{"$ref": "./path#/json/pointer"}``, resolved relative to
  the referring file inside the zip; a reference to a file that is not JSON
  is its bytes (an asset such as the music).
- A trajectory is ``{"version": 1, "points": [[t, [x, y, z], [controls]],
  ...], "takeoffTime", "landingTime"}``: segment k runs from point k-1 to
  point k, a Bézier curve through its 0 (straight), 1, 2 or 6 control
  points (degree 1, 2, 3 or 7) in normalised segment time. skybrush.js
  shifts the points' times by `takeoffTime`; so does this reader.
- Lights are ``{"version": 1, "data": base64 bytecode}`` (`bytecode`); no
  lights means constant white, as in skybrush.js.
- `location.origin` is written by Skybrush Studio as integers (1e-7 degree,
  mm); plain degrees and metres are accepted too (told apart by magnitude).
"""

from __future__ import annotations

import base64
import io
import json
import math
import posixpath
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SkybrushFormatError

_DEFAULT_LIGHTS = bytes([0x07, 127])
"""Constant white when a drone has no light program (skybrush.js: SET_WHITE for 127 frames)."""


@dataclass(frozen=True, eq=False)
class SkycTrajectory:
    """One drone's trajectory: Bézier segments between timed points."""

    times_s: np.ndarray
    """(S+1,) float64 point times with `takeoffTime` added, s, non-decreasing."""
    segments: tuple[np.ndarray, ...]
    """S arrays (n+1, 3): each segment's control points, start and end included, m."""
    takeoff_time_s: float | None = None
    landing_time_s: float | None = None

    @property
    def start_m(self) -> np.ndarray:
        """(3,) the first point, m."""
        return self.segments[0][0] if self.segments else self.first_point

    first_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) the first point (also for a trajectory with one point and no segment), m."""


@dataclass(frozen=True, eq=False)
class SkycDrone:
    """One drone of the swarm."""

    home_m: np.ndarray
    """(3,) home position, m, show frame."""
    trajectory: SkycTrajectory | None
    lights: bytes
    """Light program bytecode."""
    has_lights: bool = True
    """False when the file gave no program (the default white is used)."""
    has_yaw: bool = False
    has_pyro: bool = False
    type: str = "generic"


@dataclass(frozen=True)
class SkycCue:
    """A named instant of the show."""

    name: str
    time_s: float


@dataclass(frozen=True, eq=False)
class SkycAudio:
    """The show's music."""

    data: bytes
    filename: str
    media_type: str
    start_time_s: float
    """Show time at which the audio starts, s."""


@dataclass(frozen=True, eq=False)
class SkycPolygon:
    """One geofence polygon."""

    is_inclusion: bool
    points_m: np.ndarray
    """(P, 3) float64, show frame; z is ignored (polygons are 2-D)."""


@dataclass(frozen=True, eq=False)
class SkycShow:
    """A decoded `.skyc` show."""

    title: str
    drones: tuple[SkycDrone, ...]
    origin: tuple[float, float, float] | None = None
    """(lat deg, lon deg, amsl m) or None."""
    orientation_deg: float = 0.0
    """Show x axis, degrees clockwise from north."""
    environment_type: str = "outdoor"
    cues: tuple[SkycCue, ...] = ()
    audio: SkycAudio | None = None
    validation: dict[str, float] = field(default_factory=dict)
    """`settings.validation`: minDistance, maxVelocityXY, maxVelocityZ, maxVelocityZUp, maxAltitude."""
    geofence: tuple[SkycPolygon, ...] = ()
    geofence_action: str | None = None
    segments: dict[str, tuple[float, float]] = field(default_factory=dict)
    """`meta.segments`: takeoff, show, landing windows, s."""
    ignored: tuple[str, ...] = ()
    """Keys read but not used, for the one-line notes."""


# ----------------------------------------------------------------------------------------------- reading


class _Archive:
    """The zip's members and `$ref` resolution."""

    def __init__(self, data: bytes, name: str):
        self.name = name
        try:
            zf = zipfile.ZipFile(io.BytesIO(data))
            self.members = {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError) as exc:
            raise SkybrushFormatError(f"{name}: not a Skybrush compiled show (.skyc is a zip archive): {exc}") from exc
        self.cache: dict[str, Any] = {}

    def load(self, path: str, where: str) -> Any:
        path = posixpath.normpath(path).lstrip("/")
        if path in self.cache:
            return self.cache[path]
        if path not in self.members:
            raise SkybrushFormatError(f"{self.name}: {where}: refers to {path!r}, which is not in the archive")
        raw = self.members[path]
        if path.endswith((".json",)):
            try:
                value = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise SkybrushFormatError(f"{self.name}: {path}: not valid JSON ({exc})") from exc
        else:
            value = raw
        self.cache[path] = value
        return value

    def resolve(self, value: Any, base: str, where: str, depth: int = 0) -> Any:
        """Replace every `$ref` object below `value`, recursively."""
        if depth > 32:
            raise SkybrushFormatError(f"{self.name}: {where}: $ref chain deeper than 32 (a cycle?)")
        if isinstance(value, dict):
            if "$ref" in value and isinstance(value["$ref"], str):
                ref = value["$ref"]
                file, _, pointer = ref.partition("#")
                target_path = posixpath.normpath(posixpath.join(base, file)) if file else base_file(base)
                doc = self.load(target_path, where)
                doc = _pointer(doc, pointer, f"{self.name}: {where}: $ref {ref!r}")
                return self.resolve(doc, posixpath.dirname(target_path), where, depth + 1)
            return {k: self.resolve(v, base, f"{where}.{k}" if where else k, depth) for k, v in value.items()}
        if isinstance(value, list):
            return [self.resolve(v, base, f"{where}[{i}]", depth) for i, v in enumerate(value)]
        return value


def base_file(base: str) -> str:
    """`show.json` of the archive's root for a `#pointer`-only reference (rare)."""
    return posixpath.join(base, "show.json")


def _pointer(doc: Any, pointer: str, where: str) -> Any:
    if not pointer or pointer == "/":
        return doc
    for part in pointer.lstrip("/").split("/"):
        part = part.replace("~1", "/").replace("~0", "~")
        if isinstance(doc, dict) and part in doc:
            doc = doc[part]
        elif isinstance(doc, list) and part.isdigit() and int(part) < len(doc):
            doc = doc[int(part)]
        else:
            raise SkybrushFormatError(f"{where}: JSON pointer {pointer!r} does not exist")
    return doc


class _Check:
    """Typed access to a JSON object with messages naming the key path."""

    def __init__(self, file: str, path: str, value: Any):
        self.file, self.path, self.value = file, path, value

    def fail(self, message: str) -> None:
        raise SkybrushFormatError(f"{self.file}: {self.path}: {message}")

    def sub(self, key: str | int) -> "_Check":
        v = self.value
        if isinstance(key, int):
            return _Check(self.file, f"{self.path}[{key}]", v[key])
        return _Check(self.file, f"{self.path}.{key}" if self.path else key, v.get(key) if isinstance(v, dict) else None)

    def obj(self, optional: bool = False) -> dict | None:
        if self.value is None and optional:
            return None
        if not isinstance(self.value, dict):
            self.fail(f"expected an object, got {_kind(self.value)}")
        return self.value

    def number(self, optional: bool = False) -> float | None:
        v = self.value
        if v is None and optional:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"expected a number, got {_kind(v)}")
        return float(v)

    def vec3(self) -> np.ndarray:
        v = self.value
        if (not isinstance(v, list) or len(v) not in (2, 3) or
                any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
            self.fail(f"expected [x, y, z] in m, got {_kind(v)}")
        return np.array(list(v) + [0.0] * (3 - len(v)), dtype=float)


def _kind(v: Any) -> str:
    if v is None:
        return "nothing"
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    s = repr(v)
    return s if len(s) < 40 else s[:37] + "..."


def read_skyc(path: str | Path) -> SkycShow:
    """Read a `.skyc` file.

    Args:
        path: the file.

    Returns:
        The decoded show.

    Raises:
        SkybrushFormatError: unreadable, not a zip, a missing reference, or a
            malformed value (one line naming the file and the key path).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SkybrushFormatError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return decode_skyc(data, str(path))


def decode_skyc(data: bytes, name: str = "<skyc>") -> SkycShow:
    """Decode the bytes of a `.skyc` file; see :func:`read_skyc`.

    Args:
        data: the file's bytes.
        name: the file name, for messages.
    """
    arc = _Archive(data, name)
    root = arc.resolve(arc.load("show.json", "show.json"), "", "")
    top = _Check(name, "", root)
    top.obj()
    version = root.get("version")
    if version != 1:
        top.sub("version").fail(f"expected 1 (the version this reader knows), got {_kind(version)}")
    ignored: list[str] = []
    meta = top.sub("meta").obj(optional=True) or {}
    title = meta.get("title") if isinstance(meta.get("title"), str) else (Path(name).stem or "Skybrush show")
    segments = {}
    for key, win in (meta.get("segments") or {}).items():
        if isinstance(win, list) and len(win) == 2 and all(isinstance(x, (int, float)) for x in win):
            segments[key] = (float(win[0]), float(win[1]))
    offset = float(meta.get("timestampOffset") or 0.0)
    if offset:
        ignored.append(f"meta.timestampOffset = {offset:g} s (times are used as they are)")

    env = top.sub("environment").obj(optional=True) or {}
    origin, orientation = None, 0.0
    loc = env.get("location")
    if isinstance(loc, dict):
        lc = top.sub("environment").sub("location")
        o = loc.get("origin")
        if not isinstance(o, list) or len(o) not in (2, 3) or not all(isinstance(x, (int, float)) for x in o):
            lc.sub("origin").fail(f"expected [lat, lon, amsl?], got {_kind(o)}")
        lat, lon = float(o[0]), float(o[1])
        amsl = float(o[2]) if len(o) > 2 and o[2] is not None else 0.0
        if abs(lat) > 90 or abs(lon) > 180:      # Skybrush Studio writes 1e-7 degrees and mm
            lat, lon, amsl = lat / 1e7, lon / 1e7, amsl / 1e3
        if abs(lat) > 90 or abs(lon) > 180:
            lc.sub("origin").fail(f"latitude {lat:g} / longitude {lon:g} out of range")
        origin = (lat, lon, amsl)
        orientation = lc.sub("orientation").number(optional=True) or 0.0
    env_type = env.get("type") if isinstance(env.get("type"), str) else "outdoor"
    if env.get("cameras"):
        ignored.append("environment.cameras")

    settings = top.sub("settings").obj(optional=True) or {}
    st = top.sub("settings")
    cues = []
    cue_sheet = settings.get("cues")
    if isinstance(cue_sheet, dict):
        for i, item in enumerate(cue_sheet.get("items") or []):
            c = st.sub("cues").sub("items").sub(i)
            c.obj()
            nm = item.get("name")
            if not isinstance(nm, str):
                c.sub("name").fail(f"expected a string, got {_kind(nm)}")
            cues.append(SkycCue(nm, c.sub("time").number()))
    validation = {}
    val = settings.get("validation")
    if isinstance(val, dict):
        for key in ("minDistance", "maxVelocityXY", "maxVelocityZ", "maxVelocityZUp", "maxAltitude"):
            if val.get(key) is not None:
                validation[key] = st.sub("validation").sub(key).number()
    polygons = []
    action = None
    fence = settings.get("geofence")
    if isinstance(fence, dict):
        fc = st.sub("geofence")
        action = fence.get("action") if isinstance(fence.get("action"), str) else None
        for i, poly in enumerate(fence.get("polygons") or []):
            pc = fc.sub("polygons").sub(i)
            pc.obj()
            pts = poly.get("points")
            if not isinstance(pts, list) or len(pts) < 3:
                pc.sub("points").fail(f"expected three or more points, got {_kind(pts)}")
            arr = np.stack([pc.sub("points").sub(k).vec3() for k in range(len(pts))])
            polygons.append(SkycPolygon(bool(poly.get("isInclusion", True)), arr))

    audio = None
    media = root.get("media")
    if isinstance(media, dict) and isinstance(media.get("audio"), dict):
        ac = top.sub("media").sub("audio")
        a = media["audio"]
        raw = a.get("data")
        if isinstance(raw, str):
            try:
                raw = base64.b64decode(raw, validate=True)
            except (ValueError, TypeError) as exc:
                ac.sub("data").fail(f"not base64 ({exc})")
        if not isinstance(raw, bytes):
            ac.sub("data").fail(f"expected base64 text or a reference to a file, got {_kind(raw)}")
        ref = (_raw_ref(arc, "show.json", ("media", "audio", "data")) or "")
        filename = a.get("filename") if isinstance(a.get("filename"), str) else (posixpath.basename(ref) or "music.mp3")
        audio = SkycAudio(raw, filename, a.get("mediaType") or "audio/mpeg",
                          ac.sub("startTime").number(optional=True) or 0.0)

    swarm = top.sub("swarm")
    swarm.obj()
    drones_raw = swarm.sub("drones").value
    if not isinstance(drones_raw, list) or not drones_raw:
        swarm.sub("drones").fail(f"expected one or more drones, got {_kind(drones_raw)}")
    drones = tuple(_drone(swarm.sub("drones").sub(i)) for i in range(len(drones_raw)))
    return SkycShow(title, drones, origin, float(orientation), env_type, tuple(cues), audio, validation,
                    tuple(polygons), action, segments, tuple(ignored))


def _raw_ref(arc: _Archive, file: str, keys: tuple[str, ...]) -> str | None:
    """The `$ref` string at a key path of an unresolved file, if there is one (for asset file names)."""
    doc = arc.cache.get(file)
    for k in keys:
        if not isinstance(doc, dict):
            return None
        doc = doc.get(k)
    if isinstance(doc, dict) and isinstance(doc.get("$ref"), str):
        return doc["$ref"].partition("#")[0]
    return None


def _drone(dc: _Check) -> SkycDrone:
    dc.obj()
    sc = dc.sub("settings")
    s = sc.obj()
    home = sc.sub("home").vec3() if s.get("home") is not None else None
    traj = None
    if s.get("trajectory") is not None:
        traj = _trajectory(sc.sub("trajectory"))
    if home is None:
        if traj is None:
            sc.sub("home").fail("expected a home position or a trajectory")
        home = traj.start_m.copy()
    lights_raw = s.get("lights")
    has_lights = lights_raw is not None
    lights = _DEFAULT_LIGHTS
    if has_lights:
        lc = sc.sub("lights")
        lc.obj()
        if lights_raw.get("version", 1) != 1:
            lc.sub("version").fail(f"expected 1, got {_kind(lights_raw.get('version'))}")
        data = lights_raw.get("data")
        if isinstance(data, bytes):
            lights = data
        elif isinstance(data, str):
            try:
                lights = base64.b64decode(data, validate=True)
            except (ValueError, TypeError) as exc:
                lc.sub("data").fail(f"not base64 ({exc})")
        else:
            lc.sub("data").fail(f"expected base64 bytecode, got {_kind(data)}")
    kind = dc.value.get("type") if isinstance(dc.value.get("type"), str) else "generic"
    return SkycDrone(home, traj, lights, has_lights, s.get("yawControl") is not None, s.get("pyro") is not None, kind)


def _trajectory(tc: _Check) -> SkycTrajectory:
    t = tc.obj()
    if t.get("version", 1) != 1:
        tc.sub("version").fail(f"expected 1, got {_kind(t.get('version'))}")
    pts = t.get("points")
    pc = tc.sub("points")
    if not isinstance(pts, list) or not pts:
        pc.fail(f"expected a list of [t, [x, y, z], [control points]], got {_kind(pts)}")
    takeoff = tc.sub("takeoffTime").number(optional=True)
    landing = tc.sub("landingTime").number(optional=True)
    shift = takeoff or 0.0
    times, segs = [], []
    prev = None
    for i, p in enumerate(pts):
        ic = pc.sub(i)
        if not isinstance(p, list) or len(p) not in (2, 3):
            ic.fail(f"expected [t, [x, y, z], [control points]], got {_kind(p)}")
        tt = ic.sub(0).number()
        xyz = ic.sub(1).vec3()
        ctrl_raw = p[2] if len(p) > 2 and p[2] is not None else []
        if not isinstance(ctrl_raw, list) or len(ctrl_raw) not in (0, 1, 2, 6):
            ic.sub(2).fail(f"expected 0, 1, 2 or 6 control points, got {_kind(ctrl_raw)}")
        ctrl = [ic.sub(2).sub(k).vec3() for k in range(len(ctrl_raw))]
        if times and tt + shift < times[-1] - 1e-9:
            ic.sub(0).fail(f"time {tt:g} s is earlier than the previous point's {times[-1] - shift:g} s")
        if prev is not None:
            segs.append(np.stack([prev, *ctrl, xyz]))
        times.append(tt + shift)
        prev = xyz
    first = _Check("", "", pts[0][1]).vec3()
    return SkycTrajectory(np.array(times), tuple(segs), takeoff, landing, first)


# ----------------------------------------------------------------------------------------------- writing


def encode_skyc(show: SkycShow) -> bytes:
    """A `.skyc` archive (deterministic bytes): `show.json` plus one trajectory and one lights file per drone.

    Coordinates and times are written to 1e-6 (m, s): finer than Skybrush
    Studio's millimetres, so that short pieces keep their derivatives; the music, when present, is a file under
    `assets/` referenced from `media.audio.data`.

    Args:
        show: the show; every drone must have a trajectory.

    Returns:
        The archive bytes.
    """
    members: dict[str, bytes] = {}
    drones = []
    width = max(2, len(str(len(show.drones))))
    for i, d in enumerate(show.drones):
        base = f"drones/drone_{i + 1:0{width}d}"
        tr = d.trajectory
        assert tr is not None, "every exported drone has a trajectory"
        shift = tr.takeoff_time_s or 0.0
        points = [[_r(tr.times_s[0] - shift, 6), _xyz(tr.first_point), []]]
        for k, seg in enumerate(tr.segments):
            points.append([_r(tr.times_s[k + 1] - shift, 6), _xyz(seg[-1]), [_xyz(c) for c in seg[1:-1]]])
        traj = {"version": 1, "points": points}
        if tr.takeoff_time_s is not None:
            traj["takeoffTime"] = _r(tr.takeoff_time_s, 3)
        if tr.landing_time_s is not None:
            traj["landingTime"] = _r(tr.landing_time_s, 3)
        members[f"{base}/trajectory.json"] = _json(traj)
        members[f"{base}/lights.json"] = _json({"version": 1, "data": base64.b64encode(d.lights).decode("ascii")})
        drones.append({"type": d.type, "settings": {
            "home": _xyz(d.home_m),
            "trajectory": {"$ref": f"./{base}/trajectory.json#"},
            "lights": {"$ref": f"./{base}/lights.json#"},
        }})
    spec: dict[str, Any] = {"version": 1, "meta": {"title": show.title}}
    env: dict[str, Any] = {"type": show.environment_type}
    if show.origin is not None:
        lat, lon, amsl = show.origin
        env["location"] = {"origin": [int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1e3))],
                           "orientation": _r(show.orientation_deg, 3)}
    spec["environment"] = env
    if show.segments:
        spec["meta"]["segments"] = {k: [_r(a, 3), _r(b, 3)] for k, (a, b) in show.segments.items()}
    settings: dict[str, Any] = {}
    if show.cues:
        settings["cues"] = {"version": 1, "items": [{"name": c.name, "time": _r(c.time_s, 3)} for c in show.cues]}
    if show.geofence:
        fence: dict[str, Any] = {"version": 1, "polygons": [
            {"isInclusion": p.is_inclusion, "points": [_xyz(q) for q in p.points_m]} for p in show.geofence]}
        if show.geofence_action:
            fence["action"] = show.geofence_action
        settings["geofence"] = fence
    if show.validation:
        settings["validation"] = {k: _r(v, 3) for k, v in show.validation.items()}
    if settings:
        spec["settings"] = settings
    if show.audio is not None:
        asset = f"assets/{posixpath.basename(show.audio.filename) or 'music.mp3'}"
        members[asset] = show.audio.data
        spec["media"] = {"audio": {"data": {"$ref": f"./{asset}"}, "filename": posixpath.basename(asset),
                                   "mediaType": show.audio.media_type, "startTime": _r(show.audio.start_time_s, 3)}}
    spec["swarm"] = {"drones": drones}
    from ..showfile.archive import deterministic_zip

    return deterministic_zip({"show.json": _json(spec), **members})


def _r(v: float, nd: int) -> float:
    out = round(float(v), nd)
    return out + 0.0  # no "-0.0"


def _xyz(p: np.ndarray) -> list[float]:
    return [_r(v, 6) for v in p]


def _json(obj: Any) -> bytes:
    return (json.dumps(obj, separators=(",", ":"), ensure_ascii=False) + "\n").encode("utf-8")
