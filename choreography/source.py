"""Show source model: parse and validate `shows/*.toml` into frozen dataclasses.

The format is documented key by key in `docs/show-format.md`. Everything is
checked here, at the boundary: the compiler downstream only sees typed values in
SI units (degrees become radians only where geometry needs them). Every error
names the file, the key path (``formation[3].shape.radius``) and, where it can
be found, the line.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ShowSourceError, ShowSourceErrors

DEFAULT_BREACH_SPEED = 2.0
"""Default `environment.breach_speed`, m/s: the paper's ground speed at a soft breach (section 7.3.1). Planned
paths stay in the performance zone, 10 m inside the soft fence by default, so a drone crossing it is far off its
plan (the autopilot's tracking-error limit is 5 m). With it the defaults fit together: 2 + 4 m/s wind, braking at
3 m/s^2, drifts 9.0 m past the soft fence, inside the 10 m to the hard one."""

SHAPE_KINDS = ("grid", "line", "circle", "star", "sphere", "heart", "points")
PLANES = ("xy", "xz", "yz")

_NAMED_COLORS = {
    "off": (0, 0, 0),
    "black": (0, 0, 0),
    "white": (255, 255, 255),
    "red": (255, 0, 0),
    "green": (0, 255, 0),
    "blue": (0, 0, 255),
    "yellow": (255, 255, 0),
    "cyan": (0, 255, 255),
    "magenta": (255, 0, 255),
    "orange": (255, 128, 0),
    "purple": (128, 0, 255),
    "pink": (255, 105, 180),
    "gold": (255, 200, 40),
}


@dataclass(frozen=True)
class Origin:
    """Geodetic show origin."""

    lat_deg: float
    """Latitude, degrees north."""
    lon_deg: float
    """Longitude, degrees east."""
    amsl_m: float
    """Altitude of the ground at the origin above mean sea level, metres."""


@dataclass(frozen=True)
class ShowMeta:
    """The `[show]` table."""

    name: str
    """Human-readable show name."""
    n_drones: int
    """Number of drones in the fleet."""
    origin: Origin
    """Geodetic origin of the show frame."""
    heading_deg: float
    """Show x axis, degrees clockwise from north."""
    rate_hz: float
    """Sample rate of exported per-drone files, Hz."""


@dataclass(frozen=True)
class VehicleLimits:
    """The `[vehicle]` table: limits every compiled path must respect."""

    max_speed_xy: float
    """Norm of the horizontal velocity, m/s."""
    max_speed_up: float
    """Climb rate, m/s."""
    max_speed_down: float
    """Descent rate, m/s."""
    max_accel: float
    """Norm of the 3-D acceleration, m/s^2."""
    max_jerk: float
    """Norm of the 3-D jerk, m/s^3."""
    endurance_s: float
    """Flight time one battery gives, s."""


@dataclass(frozen=True)
class SafetyConfig:
    """The `[safety]` table."""

    min_separation: float
    """Centre-to-centre distance any two airborne drones keep, m."""
    min_altitude: float
    """Lowest altitude allowed outside take-off and landing, m."""
    contingency_separation: float
    """Clearance every contingency route is proven to keep, m (default: min_separation)."""
    contingency_window: float
    """Longest window of abort instants sharing a departure, s."""
    contingency_delay: float
    """Longest wait between an abort and its route's departure, s."""
    descent_speed: float
    """Descent rate of a safety descent without GPS, m/s."""
    descent_drift: float
    """Horizontal drift speed assumed for a safety descent without GPS, m/s."""
    detour_spread: float = 15.0
    """Farthest a layer detour may take a drone from its straight path, m."""


@dataclass(frozen=True)
class GeofenceConfig:
    """The `[geofence]` table: boxes centred on the origin in x, y; z from the ground."""

    performance: tuple[float, float, float]
    """Box every planned point stays in, (length x, width y, height z), m."""
    soft: tuple[float, float, float]
    """Breach triggers return home, m."""
    hard: tuple[float, float, float]
    """Breach triggers flight termination, m."""
    safety: tuple[float, float, float] | None = None
    """Safety boundary the public is kept out of, m; None: only computed and reported."""


@dataclass(frozen=True)
class EnvironmentConfig:
    """The `[environment]` table: conditions the geofence margins must cover (paper 7.3.1)."""

    max_wind: float
    """Strongest wind the show flies in, m/s."""
    breach_speed: float
    """Ground speed of a drone as it crosses the soft fence, m/s (the paper's 2 m/s)."""


@dataclass(frozen=True)
class Shape:
    """A formation's shape, before it is turned into points.

    Only the fields of the given `kind` are meaningful; the others keep their
    defaults. Lengths are metres, angles degrees (as written by the user).
    """

    kind: str
    """One of `SHAPE_KINDS`."""
    center: tuple[float, float, float]
    """Centre of the shape in the show frame, m."""
    plane: str = "xz"
    """Plane the 2-D shape is drawn in: `xy`, `xz` or `yz`."""
    orientation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Extra rotation about the show x, y, z axes (extrinsic), degrees."""
    count: int = 0
    """Number of drones on the shape (circle, line, star, sphere, heart)."""
    rows: int = 0
    """Grid rows."""
    cols: int = 0
    """Grid columns."""
    spacing: tuple[float, float] = (0.0, 0.0)
    """Grid spacing along the plane's first and second axis, m."""
    length: float = 0.0
    """Line length, m."""
    radius: float = 0.0
    """Circle or sphere radius, m."""
    start_angle_deg: float = 90.0
    """Angle of a circle's first point in its plane, degrees (90 = top)."""
    tips: int = 0
    """Number of star tips (the `points` key of a star)."""
    outer: float = 0.0
    """Star tip radius, m."""
    inner: float = 0.0
    """Star notch radius, m."""
    size: float = 0.0
    """Heart width, m."""
    points: tuple[tuple[float, float, float], ...] = ()
    """Explicit offsets from `center` (kind `points`), m."""


@dataclass(frozen=True)
class Lights:
    """A formation's lights."""

    kind: str
    """`color`, `gradient` or `rainbow`."""
    colors: tuple[tuple[int, int, int], ...]
    """RGB 0-255: one for `color`, two or more for `gradient`, empty for `rainbow`."""
    axis: tuple[float, float, float]
    """Unit axis in the show frame along which a gradient or rainbow runs."""
    fade_s: float
    """Seconds over which the colour fades in, ending when the formation is reached."""
    fixed: bool = False
    """The gradient, rainbow or image is a field fixed in space (see `choreography.effects`)."""
    effect: Any = None
    """An `effects.Effect` played through the hold, or None."""
    image: Any = None
    """An `effects.Image` for kind `image`, or None."""


MOTION_KINDS = ("rotate", "spiral", "path", "fountain")
PATH_STYLES = ("smooth", "segments")

TRANSITION_STYLES = ("straight", "staggered")
TRANSITION_ORDERS = ("inner_first", "outer_first", "bottom_first", "top_first", "nearest_first", "farthest_first")
ASSIGNMENTS = ("optimal", "keep")
LANDING_STYLES = ("together", "rings", "staggered")
LANDING_ORDERS = ("outer_first", "inner_first")


@dataclass(frozen=True)
class Transition:
    """How a formation is reached from the previous one (the formation's `transition` table)."""

    style: str = "straight"
    """`straight`: every drone leaves and arrives together; `staggered`: drones leave one after another."""
    delay_per_drone_s: float = 0.5
    """Staggered: gap between consecutive departures, s."""
    order: str = "inner_first"
    """Staggered: who leaves first, one of `TRANSITION_ORDERS`."""
    assignment: str = "optimal"
    """`optimal` (CAPT) or `keep` (slot k of this formation goes to the drone on slot k of the previous)."""
    given: bool = False
    """The table was written in the source (else these are the defaults)."""


@dataclass(frozen=True)
class LandingConfig:
    """The `[landing]` table: how the fleet comes home after the last formation."""

    at_s: float | None = None
    """Show time at which the fleet leaves the last formation, s; None: the end of its hold."""
    style: str = "together"
    """`together`, `rings` or `staggered` descent from over the pads."""
    delay_s: float = 1.0
    """Rings: gap between rings; staggered: gap between drones, s."""
    order: str = "outer_first"
    """Which drones come down first, one of `LANDING_ORDERS`."""
    ring_width: float = 0.0
    """Rings: width of each ring of pads around their centre, m; 0: the closest pad spacing."""


@dataclass(frozen=True)
class Motion:
    """How a formation moves during its hold (see `choreography.motions`)."""

    kind: str
    """One of `MOTION_KINDS`."""
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Unit axis of a rotation or spiral, show frame."""
    turns: float = 0.0
    """Turns about the axis (negative: the other way)."""
    rise: float = 0.0
    """Spiral: travel along the axis, m."""
    expand: float = 0.0
    """Spiral: change of every drone's distance from the axis, m."""
    waypoints: tuple[tuple[float, float, float], ...] = ()
    """Path: offsets of the formation's centre, the first (0, 0, 0), m."""
    style: str = "smooth"
    """Path: `smooth` (minimum-jerk spline) or `segments` (straight legs, paper Fig. 12)."""
    pass_speed: float = 0.0
    """Path, `segments` style: speed through intermediate waypoints, m/s (0 stops at each)."""
    height: float = 0.0
    """Fountain: rise of each arc, m."""
    spread: float = 0.0
    """Fountain: outward travel of each arc, m."""
    period: float = 0.0
    """Fountain: seconds per cycle; 0 fills the hold."""
    cycles: int = 1
    """Fountain: arcs per drone."""
    stagger: float = 0.0
    """Fountain: delay of the outermost drones after the centre ones, s."""


@dataclass(frozen=True)
class Formation:
    """One `[[formation]]` keyframe."""

    index: int
    """Position in the file, from 0."""
    name: str
    """Formation name, used in messages and reports."""
    at_s: float
    """Show time at which the formation is reached, s."""
    hold_s: float
    """How long it is held, s."""
    shape: Shape
    """Its shape."""
    lights: Lights
    """Its lights."""
    motion: Motion | None = None
    """How it moves during the hold; None: held still."""
    via: tuple[tuple[float, float, float], ...] = ()
    """Points the formation's centre flies through on the transition into it (show frame, m); () : straight."""
    transition: Transition = Transition()
    """How it is reached from the previous formation (or the take-off)."""

    @property
    def key(self) -> str:
        """Its key path in messages, counted from 1 like every index shown to a user: ``formation[1]``."""
        return formation_key(self.index)


def formation_key(index: int) -> str:
    """The key path of the formation at `index` (from 0) in messages: ``formation[index + 1]``.

    Args:
        index: position of the `[[formation]]` table in the file, from 0.
    """
    return f"formation[{index + 1}]"


@dataclass(frozen=True)
class TakeoffConfig:
    """The `[takeoff]` table."""

    altitude_m: float
    """Altitude the fleet climbs to from its pads, m (the `h` of takeoff(h, t1, n, t2))."""
    home: Shape
    """Launch pads on the ground (kind `grid` or `points`, plane `xy`, z = 0)."""
    placement_error_m: float = 0.3
    """Standard deviation of where the crew puts a drone down around its pad, m (the take-off corrects it)."""


@dataclass(frozen=True)
class ShowSource:
    """A parsed, validated show source."""

    path: str
    """Path of the source file as given."""
    sha256: str
    """SHA-256 of the source bytes, hex."""
    show: ShowMeta
    vehicle: VehicleLimits
    safety: SafetyConfig
    geofence: GeofenceConfig
    environment: EnvironmentConfig
    takeoff: TakeoffConfig
    formations: tuple[Formation, ...]
    base_dir: str
    """Directory relative to which files named in the source are read."""
    text: str = ""
    """The source text, kept to locate keys in later messages."""
    music: Any = None
    """The soundtrack (`showfile.Music`), or None (`choreography.music`)."""
    cues: tuple = ()
    """Named instants (`showfile.Cue`), in file order."""
    networks: Any = None
    """Which link network each drone is on (`showfile.Networks`); None: the default blocks of 254."""
    landing: LandingConfig = LandingConfig()
    """The `[landing]` table."""

    def error(self, key: str, message: str) -> ShowSourceError:
        """An error about `key` of this source, with its line when it can be found."""
        return ShowSourceError(self.path, key, message, _Locator(self.text).line_of(key))

    def location(self, key: str) -> str:
        """`file:line` of `key` (or just `file` when the line cannot be found), for messages."""
        line = _Locator(self.text).line_of(key)
        return self.path if line is None else f"{self.path}:{line}"


_REQUIRED = object()


class _Locator:
    """Finds the line of a key path in TOML text (best effort, for messages).

    Indices in key paths count from 1: ``formation[2]`` is the second `[[formation]]` table.
    """

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-]+)\s*\]\]?")

    def __init__(self, text: str):
        self.lines = text.splitlines()

    def line_of(self, path: str) -> int | None:
        parts = re.findall(r"([A-Za-z0-9_\-]+)(?:\[(\d+)\])?", path)
        if not parts:
            return None
        table, idx = parts[0][0], parts[0][1]
        want = int(idx) - 1 if idx else 0
        seen = -1
        start = None
        for n, text in enumerate(self.lines):
            m = self._header.match(text)
            if m and m.group(2) == table:
                seen += 1
                if seen == want:
                    start = n
                    break
        if start is None:
            # A top-level key or an inline table on a line of its own.
            for n, text in enumerate(self.lines):
                if re.match(rf"^\s*{re.escape(table)}\s*=", text):
                    return n + 1
            return None
        best = start + 1
        n = start + 1
        for name, _ in parts[1:]:
            found = None
            for k in range(n, len(self.lines)):
                if k > start and self._header.match(self.lines[k]):
                    break
                if re.search(rf"(^|[\s{{,]){re.escape(name)}\s*=", self.lines[k]):
                    found = k
                    break
            if found is None:
                break
            best = found + 1
            n = found
        return best


class _Reader:
    """Reads one TOML table, tracking its key path and the keys it used."""

    def __init__(self, data: Any, path: str, file: str, locator: _Locator):
        self.file = file
        self.path = path
        self.locator = locator
        if not isinstance(data, dict):
            self.fail("", f"expected a table, got {_describe(data)}")
        self.data = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, message: str) -> None:
        key = self.key(name) if name else self.path
        raise ShowSourceError(self.file, key, message, self.locator.line_of(key))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _REQUIRED) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is _REQUIRED:
                typo = _nearest(name, [k for k in self.data if k not in self.used])
                if typo is not None:
                    self.fail(typo, f"unknown {self._kind(typo)}; did you mean {self._spell(name, typo)}?")
                self.fail(name, "is required but missing" + (
                    f"; add a {self._spell(name, name, required=True)} table" if self.path == "" else ""))
            return default
        return self.data[name]

    def _kind(self, name: str) -> str:
        """`key` or `table` for the user's entry `name` (for messages)."""
        value = self.data.get(name)
        if isinstance(value, dict) or (isinstance(value, list) and value and all(isinstance(v, dict) for v in value)):
            return "table"
        return "key"

    def _spell(self, known: str, written: str, required: bool = False) -> str:
        """How to write the known key `known`, in the form the user wrote `written` (a top-level table in brackets)."""
        value = self.data.get(written)
        if self.path == "" and isinstance(value, dict):
            return f"`[{known}]`"
        if self.path == "" and isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            return f"`[[{known}]]`"
        if required and self.path == "":
            return f"`[[{known}]]`" if known in _ARRAY_TABLES else f"`[{known}]`"
        return f"`{known}`"

    def number(self, name: str, default: Any = _REQUIRED, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, unit: str = "") -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(name, f"expected a number{_unit(unit)}, got {_describe(value)}")
        value = float(value)
        if gt is not None and not value > gt:
            self.fail(name, f"expected a number > {gt:g}{_unit(unit)}, got {value:g}")
        if ge is not None and not value >= ge:
            self.fail(name, f"expected a number >= {ge:g}{_unit(unit)}, got {value:g}")
        if le is not None and not value <= le:
            self.fail(name, f"expected a number <= {le:g}{_unit(unit)}, got {value:g}")
        return value

    def integer(self, name: str, default: Any = _REQUIRED, *, ge: int | None = None,
                le: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"expected an integer, got {_describe(value)}")
        if ge is not None and value < ge:
            self.fail(name, f"expected an integer >= {ge}, got {value}")
        if le is not None and value > le:
            self.fail(name, f"expected an integer <= {le}, got {value}")
        return int(value)

    def string(self, name: str, default: Any = _REQUIRED, *, choices: tuple[str, ...] = ()) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            self.fail(name, f"expected a string, got {_describe(value)}")
        if choices and value not in choices:
            self.fail(name, f"expected one of {', '.join(repr(c) for c in choices)}, got {value!r}")
        return value

    def vector(self, name: str, size: int, default: Any = _REQUIRED, *, positive: bool = False,
               unit: str = "") -> tuple[float, ...]:
        value = self.raw(name, default)
        if (not isinstance(value, (list, tuple)) or len(value) != size or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                for v in value)):
            self.fail(name, f"expected a list of {size} numbers{_unit(unit)}, got {_describe(value)}")
        if positive and any(v <= 0 for v in value):
            self.fail(name, f"expected {size} numbers > 0{_unit(unit)}, got {list(value)}")
        return tuple(float(v) for v in value)

    def table(self, name: str, default: Any = _REQUIRED) -> "_Reader | None":
        value = self.raw(name, default)
        if value is None:
            return None
        return _Reader(value, self.key(name), self.file, self.locator)

    def finish(self) -> None:
        """Refuse every key of the table that was not read, each naming the nearest known key."""
        errors = []
        for name in sorted(set(self.data) - self.used):
            near = _nearest(name, sorted(self.used))
            what = self._kind(name)
            hint = (f"did you mean {self._spell(near, name)}?" if near is not None else
                    f"known {'tables and keys' if self.path == '' else 'keys'} here: {', '.join(sorted(self.used))}")
            key = self.key(name)
            errors.append(ShowSourceError(self.file, key, f"unknown {what}; {hint}", self.locator.line_of(key)))
        if len(errors) == 1:
            raise errors[0]
        if errors:
            raise ShowSourceErrors(errors)


_ARRAY_TABLES = ("formation", "cue", "network")
"""Top-level keys written as arrays of tables (`[[formation]]`)."""


def _nearest(name: str, known: list[str]) -> str | None:
    """The known key `name` is most likely a typo of, or None (difflib's ratio, at least 0.75)."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.75)
    if not close:
        # A plural or singular of a known table (`formations`, `cues`) is a typo too.
        close = [k for k in known if name.rstrip("s") == k.rstrip("s")]
    return close[0] if close else None


class _Errors:
    """Collects the source errors of independent parts, so that all are reported together."""

    def __init__(self) -> None:
        self.items: list[ShowSourceError] = []

    def get(self, read: Any, fallback: Any = None) -> Any:
        """`read()`, or `fallback` after recording the source error it raised."""
        try:
            return read()
        except ShowSourceErrors as exc:
            self.items.extend(exc.errors)
        except ShowSourceError as exc:
            self.items.append(exc)
        return fallback

    def raise_any(self) -> None:
        """Raise what was recorded (each problem once): the error itself when there is one, else all of them."""
        seen: set[str] = set()
        self.items = [e for e in self.items if not (str(e) in seen or seen.add(str(e)))]
        if len(self.items) == 1:
            raise self.items[0]
        if self.items:
            raise ShowSourceErrors(self.items)


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}" if len(value) > 4 else repr(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def parse_color(text: Any, fail) -> tuple[int, int, int]:
    """Parse `#rrggbb`, `#rgb` or a colour name into 0-255 RGB.

    Args:
        text: the value from the file.
        fail: callable taking a message, raising the located error.

    Returns:
        (r, g, b) integers 0-255.
    """
    if isinstance(text, str):
        name = text.strip().lower()
        if name in _NAMED_COLORS:
            return _NAMED_COLORS[name]
        m = re.fullmatch(r"#([0-9a-f]{6}|[0-9a-f]{3})", name)
        if m:
            h = m.group(1)
            if len(h) == 3:
                h = "".join(c * 2 for c in h)
            return (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))
    fail(f"expected a colour '#rrggbb', '#rgb' or one of {', '.join(sorted(_NAMED_COLORS))}; "
         f"got {_describe(text)}")
    raise AssertionError("unreachable")


_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def _read_axis(r: _Reader, name: str, default: str) -> tuple[float, float, float]:
    value = r.raw(name, default)
    if isinstance(value, str):
        if value not in _AXES:
            r.fail(name, f"expected 'x', 'y', 'z' or a list of 3 numbers, got {value!r}")
        return _AXES[value]
    vec = r.vector(name, 3)
    norm = math.sqrt(sum(v * v for v in vec))
    if norm == 0:
        r.fail(name, "expected a non-zero axis, got [0, 0, 0]")
    return tuple(v / norm for v in vec)  # type: ignore[return-value]


def _read_lights(r: _Reader | None, base_dir: Path | None = None, shape: Shape | None = None) -> Lights:
    if r is None:
        return Lights("color", ((255, 255, 255),), (1.0, 0.0, 0.0), 0.0)
    kinds = ("color", "gradient", "rainbow", "image")
    given = [k for k in kinds if r.has(k)]
    if not given:
        for k in r.data:
            near = _nearest(k, list(kinds))
            if near is not None:
                r.fail(k, f"unknown key; did you mean `{near}`?")
    if len(given) != 1:
        r.fail("", "expected exactly one of 'color', 'gradient', 'rainbow' or 'image'"
               + (f"; got {', '.join(given)}" if given else ""))
    kind = given[0]
    fade = r.number("fade", 0.0, ge=0.0, unit="s")
    if kind == "color":
        colors = (parse_color(r.raw("color"), lambda m: r.fail("color", m)),)
        axis = _AXES["x"]
    elif kind == "gradient":
        value = r.raw("gradient")
        if not isinstance(value, list) or len(value) < 2:
            r.fail("gradient", f"expected a list of two or more colours, got {_describe(value)}")
        colors = tuple(parse_color(c, lambda m, i=i: r.fail(f"gradient[{i + 1}]", m))
                       for i, c in enumerate(value))
        axis = _read_axis(r, "axis", "x")
    elif kind == "rainbow":
        if r.raw("rainbow") is not True:
            r.fail("rainbow", "expected true")
        colors = ()
        axis = _read_axis(r, "axis", "x")
    else:
        colors, axis = (), _AXES["x"]
    return _read_effects(r, kind, colors, axis, fade, base_dir or Path.cwd(), shape)


def _read_effects(r: _Reader, kind: str, colors, axis, fade: float, base_dir: Path, shape: Shape | None) -> Lights:
    """The `fixed`, `effect` and `image` keys of a lights table (`choreography.effects`)."""
    from . import effects

    fixed = r.raw("fixed", False)
    if not isinstance(fixed, bool):
        r.fail("fixed", f"expected true or false, got {_describe(fixed)}")
    if fixed and kind == "color":
        r.fail("fixed", "a single colour looks the same everywhere; 'fixed' needs a gradient, rainbow or image")
    eff = r.table("effect", None)
    effect = effects.read_effect(eff) if eff is not None else None
    image = None
    if kind == "image":
        name = r.string("image")
        pixels = effects.read_image(base_dir / name, lambda m: r.fail("image", m))
        default_plane = shape.plane if shape is not None and shape.kind not in ("sphere", "points") else "xz"
        plane = r.string("plane", default_plane, choices=PLANES)
        e_u, e_v = effects.plane_axes(plane, shape.orientation_deg if shape is not None else (0.0, 0.0, 0.0))
        image = effects.Image(name, pixels, tuple(e_u), tuple(e_v))
    r.finish()
    return Lights(kind, colors, axis, fade, fixed, effect, image)


def _read_motion(r: _Reader | None) -> Motion | None:
    if r is None:
        return None
    kind = r.string("kind", choices=MOTION_KINDS)
    if kind in ("rotate", "spiral"):
        axis = _read_axis(r, "axis", "z")
        turns = r.number("turns", unit="turns")
        if turns == 0:
            r.fail("turns", "expected a non-zero number of turns")
        rise = r.number("rise", 0.0, unit="m") if kind == "spiral" else 0.0
        expand = r.number("expand", 0.0, unit="m") if kind == "spiral" else 0.0
        r.finish()
        return Motion(kind, axis=axis, turns=turns, rise=rise, expand=expand)
    if kind == "path":
        pts = _read_xyz_list(r, "waypoints", min_len=2)
        if pts[0] != (0.0, 0.0, 0.0):
            r.fail("waypoints[1]", f"the path starts at the formation's own position: expected [0, 0, 0], "
                   f"got {list(pts[0])}")
        if all(p == pts[0] for p in pts):
            r.fail("waypoints", "expected at least one waypoint away from [0, 0, 0]")
        style = r.string("style", "smooth", choices=PATH_STYLES)
        pass_speed = r.number("pass_speed", 0.0, ge=0.0, unit="m/s") if style == "segments" else 0.0
        r.finish()
        return Motion(kind, waypoints=tuple(pts), style=style, pass_speed=pass_speed)
    height = r.number("height", 0.0, ge=0.0, unit="m")
    spread = r.number("spread", 0.0, ge=0.0, unit="m")
    if height == 0 and spread == 0:
        r.fail("height", "a fountain needs height > 0 or spread > 0")
    period = r.number("period", 0.0, ge=0.0, unit="s")
    cycles = r.integer("cycles", 1, ge=1, le=1000)
    stagger = r.number("stagger", 0.0, ge=0.0, unit="s")
    r.finish()
    return Motion(kind, height=height, spread=spread, period=period, cycles=cycles, stagger=stagger)


def _read_shape(r: _Reader, n_drones: int, base_dir: Path, *, home: bool = False) -> Shape:
    kinds = ("grid", "points") if home else SHAPE_KINDS
    kind = r.string("kind", choices=kinds)
    if home:
        center = r.vector("center", 3, (0.0, 0.0, 0.0), unit="m")
        if center[2] != 0.0:
            r.fail("center", f"launch pads are on the ground: expected z = 0, got {center[2]:g}")
    else:
        center = r.vector("center", 3, unit="m")
    fields: dict[str, Any] = {"kind": kind, "center": center}
    if kind != "points" and kind != "sphere":
        fields["plane"] = r.string("plane", "xy" if home else "xz", choices=("xy",) if home else PLANES)
    if not home:
        fields["orientation_deg"] = r.vector("orientation", 3, (0.0, 0.0, 0.0), unit="deg")
    if kind in ("line", "circle", "star", "sphere", "heart"):
        fields["count"] = r.integer("count", n_drones, ge=1)
    if kind == "grid":
        fields["rows"] = r.integer("rows", ge=1)
        fields["cols"] = r.integer("cols", ge=1)
        spacing = r.raw("spacing")
        if isinstance(spacing, list):
            fields["spacing"] = r.vector("spacing", 2, positive=True, unit="m")
        else:
            s = r.number("spacing", gt=0.0, unit="m")
            fields["spacing"] = (s, s)
    elif kind == "line":
        fields["length"] = r.number("length", ge=0.0, unit="m")
        if fields["count"] > 1 and fields["length"] == 0:
            r.fail("length", f"a line of {fields['count']} drones needs a length > 0")
    elif kind == "circle":
        fields["radius"] = r.number("radius", gt=0.0, unit="m")
        fields["start_angle_deg"] = r.number("start_angle", 90.0, unit="deg")
    elif kind == "star":
        fields["tips"] = r.integer("points", ge=2)
        fields["outer"] = r.number("outer", gt=0.0, unit="m")
        fields["inner"] = r.number("inner", gt=0.0, unit="m")
        if fields["inner"] >= fields["outer"]:
            r.fail("inner", f"expected inner < outer ({fields['outer']:g} m), got {fields['inner']:g}")
    elif kind == "sphere":
        fields["radius"] = r.number("radius", gt=0.0, unit="m")
    elif kind == "heart":
        fields["size"] = r.number("size", gt=0.0, unit="m")
    elif kind == "points":
        fields["points"] = _read_points(r, base_dir)
        if home and any(p[2] != 0.0 for p in fields["points"]):
            r.fail("points", "launch pads are on the ground: every point needs z = 0")
    r.finish()
    return Shape(**fields)


def _read_xyz_list(r: _Reader, name: str, min_len: int) -> tuple[tuple[float, float, float], ...]:
    """A list of [x, y, z] (m), each checked, with at least `min_len` entries."""
    value = r.raw(name)
    if not isinstance(value, list) or len(value) < min_len:
        r.fail(name, f"expected a list of {'two or more' if min_len > 1 else 'one or more'} [x, y, z] in m, "
               f"got {_describe(value)}")
    out = []
    for i, p in enumerate(value):
        if (not isinstance(p, list) or len(p) != 3 or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in p)):
            r.fail(f"{name}[{i + 1}]", f"expected [x, y, z] in m, got {_describe(p)}")
        out.append((float(p[0]), float(p[1]), float(p[2])))
    return tuple(out)


def _read_points(r: _Reader, base_dir: Path) -> tuple[tuple[float, float, float], ...]:
    if r.has("points") == r.has("file"):
        r.fail("", "expected exactly one of 'points' (inline list) or 'file' (CSV path)")
    if r.has("points"):
        return _read_xyz_list(r, "points", min_len=1)
    name = r.string("file")
    path = (base_dir / name)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        r.fail("file", f"cannot read {str(path)!r}: {exc.strerror or exc}")
    out = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row if c.strip()]
        if not cells or cells[0].startswith("#"):
            continue
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            if not out and lineno == 1:
                continue  # a header line such as "x,y,z"
            r.fail("file", f"{name}:{lineno}: expected three numbers x,y,z; got {','.join(cells)!r}")
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            r.fail("file", f"{name}:{lineno}: expected three numbers x,y,z; got {','.join(cells)!r}")
        out.append((vals[0], vals[1], vals[2]))
    if not out:
        r.fail("file", f"{name}: no points found")
    return tuple(out)


def parse_show(path: str | Path) -> ShowSource:
    """Read and validate a show source file.

    Args:
        path: the `.toml` file.

    Returns:
        The validated source.

    Raises:
        ShowSourceError: on any problem, naming the file, key path and line.
    """
    file = str(path)
    try:
        data_bytes = Path(path).read_bytes()
    except OSError as exc:
        raise ShowSourceError(file, "", f"cannot read the show file: {exc.strerror or exc}") from exc
    try:
        text = data_bytes.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ShowSourceError(file, "", f"not UTF-8 text (byte {exc.start})") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ShowSourceError(file, "", f"not valid TOML: {exc}") from exc
    return parse_show_data(data, file=file, text=text, sha256=hashlib.sha256(data_bytes).hexdigest(),
                           base_dir=Path(path).resolve().parent)


_NON_STATIC_TABLES = frozenset({"formation", "landing", "music", "cue", "network"})
"""Top-level tables whose reading errors do not hold back the static checks (a failed formation is left out)."""


def parse_show_data(data: dict, *, file: str = "<show>", text: str = "", sha256: str = "",
                    base_dir: Path | None = None, static_checks: bool = True) -> ShowSource:
    """Validate an already-decoded TOML document; see :func:`parse_show`.

    Args:
        data: the document as `tomllib` returns it.
        file: file name for messages.
        text: the source text, to find line numbers for messages.
        sha256: hash of the source bytes, recorded in the result.
        base_dir: directory that `file = ...` keys are relative to (default: cwd).
        static_checks: when reading finds errors, also run the compiler's checks that need no
            transition (`compile.static_errors`) on what could be read, and report their errors in the
            same round (a valid source gets them from `compile.compile_show`).

    Returns:
        The validated source.

    Raises:
        ShowSourceError: on any problem.
    """
    loc = _Locator(text)
    base_dir = base_dir or Path.cwd()
    top = _Reader(data, "", file, loc)
    # Every key and every independent part is read even when an earlier one failed, so that all of the file's
    # problems are reported together. A failed value is replaced by its default (or None, and the checks that
    # need it are skipped) only to go on reading: nothing is returned unless there was no error at all.
    errors = _Errors()
    get = errors.get

    def finish(r: "_Reader | None") -> None:
        if r is not None:
            get(r.finish)

    s = get(lambda: top.table("show"))
    meta = networks = None
    n_drones = 1
    top.used.add("network")                   # read with the show table (below)
    if s is not None:
        name = get(lambda: s.string("name"))
        n_drones = get(lambda: s.integer("drones", ge=1, le=10000), 1)
        o = get(lambda: s.table("origin"))
        origin = None
        if o is not None:
            origin = Origin(get(lambda: o.number("lat", ge=-90, le=90, unit="deg"), 0.0),
                            get(lambda: o.number("lon", ge=-180, le=180, unit="deg"), 0.0),
                            get(lambda: o.number("amsl", 0.0, unit="m"), 0.0))
            finish(o)
        meta = ShowMeta(name, n_drones, origin, get(lambda: s.number("heading", 0.0, unit="deg"), 0.0),
                        get(lambda: s.number("rate", 50.0, gt=0.0, le=1000.0, unit="Hz"), 50.0))
        networks = get(lambda: _read_networks(top, s, n_drones))
        finish(s)

    v = get(lambda: top.table("vehicle", {}))
    vehicle = VehicleLimits(*(get(lambda k=k, d=d, u=u: v.number(k, d, gt=0, unit=u), d) if v is not None else d
                              for k, d, u in (("max_speed_xy", 6.0, "m/s"), ("max_speed_up", 2.5, "m/s"),
                                              ("max_speed_down", 2.0, "m/s"), ("max_accel", 3.0, "m/s^2"),
                                              ("max_jerk", 10.0, "m/s^3"), ("endurance", 1500.0, "s"))))
    finish(v)

    sf = get(lambda: top.table("safety", {})) or _Reader({}, "safety", file, loc)
    min_sep = get(lambda: sf.number("min_separation", 1.5, gt=0, unit="m"), 1.5)
    safety = SafetyConfig(min_sep, get(lambda: sf.number("min_altitude", 2.5, ge=0, unit="m"), 2.5),
                          get(lambda: sf.number("contingency_separation", min_sep, gt=0, unit="m"), min_sep),
                          get(lambda: sf.number("contingency_window", 5.0, gt=0, le=60.0, unit="s"), 5.0),
                          get(lambda: sf.number("contingency_delay", 60.0, gt=0, unit="s"), 60.0),
                          get(lambda: sf.number("descent_speed", 1.0, gt=0, unit="m/s"), 1.0),
                          get(lambda: sf.number("descent_drift", 0.2, ge=0, unit="m/s"), 0.2),
                          get(lambda: sf.number("detour_spread", 15.0, ge=0, unit="m"), 15.0))
    if safety.contingency_delay < safety.contingency_window:
        get(lambda: sf.fail("contingency_delay", f"expected at least safety.contingency_window = "
                            f"{safety.contingency_window:g} s, got {safety.contingency_delay:g}"))
    finish(sf)

    g = get(lambda: top.table("geofence", {})) or _Reader({}, "geofence", file, loc)
    boxes = {k: get(lambda k=k, d=d: g.vector(k, 3, d, positive=True, unit="m"))
             for k, d in (("performance", (80.0, 80.0, 60.0)), ("soft", (100.0, 100.0, 70.0)),
                          ("hard", (120.0, 120.0, 80.0)))}
    fence_safety = get(lambda: g.vector("safety", 3, None, positive=True, unit="m")) if g.has("safety") else None
    g.used.add("safety")
    for inner, outer in (("performance", "soft"), ("soft", "hard")):
        a, b = boxes[inner], boxes[outer]
        if a is not None and b is not None and any(x >= y for x, y in zip(a, b)):
            get(lambda: g.fail(outer, f"expected every side larger than {inner} {list(a)}, got {list(b)}"))
    if boxes["hard"] is not None and fence_safety is not None and any(
            x > y for x, y in zip(boxes["hard"], fence_safety)):
        get(lambda: g.fail("safety", f"expected no side smaller than hard {list(boxes['hard'])}, "
                           f"got {list(fence_safety)}"))
    finish(g)
    geofence = GeofenceConfig(boxes["performance"], boxes["soft"], boxes["hard"], fence_safety)

    e = get(lambda: top.table("environment", {})) or _Reader({}, "environment", file, loc)
    environment = EnvironmentConfig(get(lambda: e.number("max_wind", 4.0, ge=0.0, unit="m/s"), 4.0),
                                    get(lambda: e.number("breach_speed", DEFAULT_BREACH_SPEED, ge=0.0, unit="m/s"),
                                        DEFAULT_BREACH_SPEED))
    finish(e)

    t = get(lambda: top.table("takeoff"))
    takeoff = None
    if t is not None:
        altitude = get(lambda: t.number("altitude", gt=0, unit="m"))
        if altitude is not None and altitude < safety.min_altitude:
            get(lambda: t.fail("altitude", f"expected at least safety.min_altitude = {safety.min_altitude:g} m, "
                               f"got {altitude:g}"))
        if altitude is not None and geofence.performance is not None and altitude > geofence.performance[2]:
            get(lambda: t.fail("altitude", f"expected at most the performance zone height "
                               f"{geofence.performance[2]:g} m, got {altitude:g}"))
        home = get(lambda: _read_shape(t.table("home"), n_drones, base_dir, home=True))
        placement = get(lambda: t.number("placement_error", 0.3, ge=0.0, unit="m"), 0.3)
        finish(t)
        takeoff = TakeoffConfig(altitude, home, placement)

    from .music import CueSheet, read_cues, read_music

    music = get(lambda: read_music(top, base_dir))
    cue_sheet = get(lambda: read_cues(top, _Reader))
    formations = []
    raw_forms = get(lambda: top.raw("formation"))
    last_end: float | None = 0.0
    if raw_forms is not None and (not isinstance(raw_forms, list) or not raw_forms):
        get(lambda: top.fail("formation", "expected one or more [[formation]] tables"))
    elif raw_forms is not None:
        for i, fd in enumerate(raw_forms):
            form = get(lambda: _read_formation(fd, i, file, loc, cue_sheet, n_drones, base_dir, last_end, errors))
            if form is not None:
                formations.append(form)
            last_end = None if form is None else form.at_s + form.hold_s
    landing = get(lambda: _read_landing(top.table("landing", None), cue_sheet, last_end))
    finish(top)
    if errors.items and static_checks:
        # One round: the checks that need no transition run on what could be read (every formation that
        # was read without error; checks reading a table with an error wait for it to be fixed).
        from .compile import STATIC_TABLES, as_source_error, static_errors

        tops = {re.split(r"[.\[]", e.key, maxsplit=1)[0] for e in errors.items}
        if tops <= set(STATIC_TABLES) | _NON_STATIC_TABLES:
            partial = ShowSource(file, sha256, meta, vehicle, safety, geofence, environment, takeoff,
                                 tuple(formations), str(base_dir), text, None, (), networks, LandingConfig())
            errors.items.extend(as_source_error(partial, e) for e in static_errors(partial, broken=frozenset(tops))[2])
    errors.raise_any()
    return ShowSource(file, sha256, meta, vehicle, safety, geofence, environment, takeoff, tuple(formations),
                      str(base_dir), text, music, (cue_sheet or CueSheet(())).cues, networks, landing)


def _read_formation(fd: Any, i: int, file: str, loc: _Locator, cue_sheet, n_drones: int, base_dir: Path,
                    last_end: float | None, errors: "_Errors") -> Formation:
    """One `[[formation]]` table (index `i` from 0), every key read; its errors go to `errors`.

    `cue_sheet` is None when the cues have an error (an `at` naming a cue is then not checked); `last_end`
    is when the previous formation's hold ends (None: that formation has an error, so the time order is not
    checked). Raises an empty `ShowSourceErrors` when any key failed (already recorded).
    """
    from .music import read_at

    get = errors.get
    before = len(errors.items)
    f = _Reader(fd, formation_key(i), file, loc)
    fname = get(lambda: f.string("name", f"formation {i + 1}"))
    if cue_sheet is None and isinstance(f.data.get("at"), str):
        f.used.add("at")
        at = None
    else:
        at = get(lambda: read_at(f, cue_sheet))
    if at is not None and last_end is not None and at < last_end:
        get(lambda: f.fail("at", f"formations must be in time order: {at:g} s is before the previous one "
                           f"ends at {last_end:g} s; set at >= {last_end:g}"))
    hold = get(lambda: f.number("hold", 0.0, ge=0.0, unit="s"))
    shape = get(lambda: _read_shape(f.table("shape"), n_drones, base_dir))
    lights = get(lambda: _read_lights(f.table("lights", None), base_dir, shape))
    motion = get(lambda: _read_motion(f.table("motion", None)))
    via = get(lambda: _read_xyz_list(f, "via", min_len=1), ()) if f.has("via") else ()
    transition = get(lambda: _read_transition(f.table("transition", None)))
    if motion is not None and hold is not None and hold <= 0:
        get(lambda: f.fail("hold", "a formation with a motion needs hold > 0 (the motion happens during the hold)"))
    get(f.finish)
    if len(errors.items) > before:
        raise ShowSourceErrors([])
    return Formation(i, fname, at, hold, shape, lights, motion, via, transition)


def _read_networks(top: _Reader, s: _Reader, n_drones: int):
    """`show.network_size` or `[[network]]` tables (`drones = "1-254"`): the fleet's link networks, checked.

    Every drone must be on exactly one network and no network may hold more than 254 (MAVLink system ids);
    without either key the drones fill networks in consecutive blocks of 254 (`showfile.networks`).
    """
    from .showfile.networks import (MAX_SYSTEM_IDS, Networks, check_networks, default_networks, format_ranges,
                                    parse_ranges)

    size = s.integer("network_size", None) if s.has("network_size") else None
    raw = top.raw("network", None)
    if size is not None and raw is not None:
        s.fail("network_size", "give either show.network_size or [[network]] tables, not both")
    if size is not None:
        if not 1 <= size <= MAX_SYSTEM_IDS:
            s.fail("network_size", f"one network holds 1..{MAX_SYSTEM_IDS} drones (MAVLink system ids), got {size}; "
                   f"use network_size = {MAX_SYSTEM_IDS} (or less) and the fleet spreads over more networks")
        return default_networks(n_drones, size)
    if raw is None:
        return default_networks(n_drones)
    if not isinstance(raw, list) or not raw:
        top.fail("network", "expected one or more [[network]] tables, each with drones = \"FIRST-LAST\"")
    members = []
    for i, nd in enumerate(raw):
        r = _Reader(nd, f"network[{i + 1}]", top.file, top.locator)
        text = r.raw("drones")
        if isinstance(text, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in text):
            text = format_ranges(text) if len(set(text)) == len(text) else ",".join(map(str, text))
        try:
            drones = parse_ranges(text)
        except ValueError as exc:
            r.fail("drones", str(exc))
        r.finish()
        if len(drones) > MAX_SYSTEM_IDS:
            keep, rest = format_ranges(drones[:MAX_SYSTEM_IDS]), format_ranges(drones[MAX_SYSTEM_IDS:])
            r.fail("drones", f"{len(drones)} drones, but one network holds at most {MAX_SYSTEM_IDS} (MAVLink "
                   f"system ids 1..{MAX_SYSTEM_IDS}); write drones = \"{keep}\" here and put \"{rest}\" in "
                   "another [[network]]")
        members.append(drones)
    problems = check_networks(members, n_drones)
    if problems:
        # Point at the network a problem names, else at the first one.
        m = re.match(r"(?:network (\d+))?", problems[0])
        k = int(m.group(1)) - 1 if m and m.group(1) else 0
        _Reader(raw[k], f"network[{k + 1}]", top.file, top.locator).fail("drones", "; ".join(problems))
    return Networks(tuple(members))


def _read_transition(r: _Reader | None) -> Transition:
    """A formation's `transition` table (defaults when absent)."""
    if r is None:
        return Transition()
    style = r.string("style", "straight", choices=TRANSITION_STYLES)
    if style == "straight":
        for name in ("delay_per_drone", "order"):
            if r.has(name):
                r.fail(name, "only applies to style = \"staggered\"; add style = \"staggered\" or remove it")
    delay = r.number("delay_per_drone", 0.5, gt=0.0, unit="s")
    order = r.string("order", "inner_first", choices=TRANSITION_ORDERS)
    assignment = r.string("assignment", "optimal", choices=ASSIGNMENTS)
    r.finish()
    return Transition(style, delay, order, assignment, True)


def _read_landing(r: _Reader | None, cue_sheet: Any, last_end: float | None) -> LandingConfig:
    """The `[landing]` table (defaults when absent); `last_end` is when the last formation's hold ends, s.

    `last_end` is None when a formation has an error and `cue_sheet` None when the cues have one: the
    landing's time is then not checked against them.
    """
    if r is None:
        return LandingConfig()
    from .music import read_at

    if cue_sheet is None and isinstance(r.data.get("at"), str):
        r.used.add("at")
        at = None
    else:
        at = read_at(r, cue_sheet) if r.has("at") else None
    if at is not None and last_end is not None and at < last_end - 1e-9:
        r.fail("at", f"the landing starts after the last formation, which ends at {last_end:g} s; "
               f"set at >= {last_end:g} or remove it (default: {last_end:g})")
    style = r.string("style", "together", choices=LANDING_STYLES)
    if style == "together":
        for name in ("delay", "order", "ring_width"):
            if r.has(name):
                r.fail(name, "only applies to style = \"rings\" or \"staggered\"; set the style or remove it")
    if style != "rings" and r.has("ring_width"):
        r.fail("ring_width", "only applies to style = \"rings\"")
    delay = r.number("delay", 1.0, gt=0.0, unit="s")
    order = r.string("order", "outer_first", choices=LANDING_ORDERS)
    ring_width = r.number("ring_width", 0.0, ge=0.0, unit="m")
    r.finish()
    return LandingConfig(at, style, delay, order, ring_width)
