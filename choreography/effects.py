"""Light effects: colour fields fixed in space, effects in time and images, compiled into per-drone colour keys.

A formation's `lights` table gives its colours (`color`, `gradient`,
`rainbow` or `image`) and optionally how they change during the hold:

- `fixed = true`: the gradient, rainbow or image is a field fixed in space,
  laid over the formation as it is reached; while the formation moves
  (a turning wheel) each drone shows the field's colour where it is, so the
  colours stay put and the drones move through them. Without it colours
  stick to the drones.
- `effect = { kind = ... }` modulates the colours in time, from the moment
  the formation is reached to the end of its hold:
  `pulse` (brightness 1 - depth (1 - cos(2 pi t / period)) / 2),
  `chase` (a band of width `width` (fraction of the span) sweeps along
  `along` (an axis, or `"order"`: drone order in the formation) once per
  `period`, entering at one end and leaving at the other; outside it the
  brightness is 1 - depth),
  `ramp` (fade from the colours to `to` over `duration`, default the hold),
  `sparkle` (each drone flashes `color` at random instants, `rate` flashes a
  second on average, each fading back over `flash` seconds; `seed` makes it
  repeatable).
- `image = "logo.png"` (PNG, relative to the show file) is mapped onto the
  formation's plane (the shape's `plane` and `orientation`, or `plane =` in
  the lights table for 3-D shapes), fitted inside the formation's extent with
  its aspect ratio kept, and sampled at each slot (bilinear); transparent
  pixels are off.

Time-varying colours are sampled at the LED update rate (`FRAME_S`, 50 Hz,
the Skybrush bytecode's unit) and reduced to linear fades between keys on
that grid wherever the fade stays within `TOLERANCE_LEVELS` of every
sample: no fade is shorter than one LED update, and a light program encodes
every key exactly.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .showfile.model import LightTrack

FRAME_S = 0.02
"""LED update period, s (the Skybrush bytecode counts 20 ms frames)."""
TOLERANCE_LEVELS = 1.5
"""Largest difference (0-255 levels, any channel) between the keys' linear fades and the sampled effect."""
EFFECT_KINDS = ("pulse", "chase", "ramp", "sparkle")
FADE_OUT_S = 1.0
"""Lights fade out over this after the last hold."""


@dataclass(frozen=True)
class Effect:
    """A time effect of a formation's lights (only the fields of its `kind` matter)."""

    kind: str
    """One of `EFFECT_KINDS`."""
    period_s: float = 1.0
    """Pulse and chase period, s."""
    depth: float = 1.0
    """Pulse and chase: how far the brightness drops, 0..1."""
    along: tuple[float, float, float] | None = None
    """Chase direction (unit axis, show frame); None: drone order."""
    width: float = 0.2
    """Chase band width, fraction of the span (0, 1]."""
    to: tuple[int, int, int] = (0, 0, 0)
    """Ramp target colour."""
    duration_s: float = 0.0
    """Ramp duration, s; 0: the hold."""
    rate_hz: float = 1.0
    """Sparkle: mean flashes per second per drone."""
    flash_s: float = 0.2
    """Sparkle: fade-back time of a flash, s."""
    color: tuple[int, int, int] = (255, 255, 255)
    """Sparkle flash colour."""
    seed: int = 0
    """Sparkle random seed."""


@dataclass(frozen=True, eq=False)
class Image:
    """A picture for the `image` lights, with the plane it is laid on."""

    path: str
    pixels: np.ndarray
    """(H, W, 4) float64 RGBA, 0..1, row 0 at the top."""
    e_u: tuple[float, float, float]
    """Unit vector of the picture's left-to-right direction, show frame."""
    e_v: tuple[float, float, float]
    """Unit vector of its bottom-to-top direction, show frame."""


def read_effect(r) -> Effect:
    """Parse an `effect = { kind = ... }` table of a formation's lights.

    Args:
        r: the source reader of the table (`choreography.source`).

    Returns:
        The effect.
    """
    from .source import parse_color

    kind = r.string("kind", choices=EFFECT_KINDS)
    fields: dict = {"kind": kind}
    if kind in ("pulse", "chase"):
        fields["period_s"] = r.number("period", 1.0, gt=0.0, unit="s")
        fields["depth"] = r.number("depth", 1.0, ge=0.0, le=1.0)
    if kind == "chase":
        along = r.raw("along", "order")
        if along == "order":
            fields["along"] = None
        else:
            from .source import _read_axis as read_axis
            fields["along"] = read_axis(r, "along", "x")
        fields["width"] = r.number("width", 0.2, gt=0.0, le=1.0)
    if kind == "ramp":
        fields["to"] = parse_color(r.raw("to", "black"), lambda m: r.fail("to", m))
        fields["duration_s"] = r.number("duration", 0.0, ge=0.0, unit="s")
    if kind == "sparkle":
        fields["rate_hz"] = r.number("rate", 1.0, gt=0.0, le=50.0, unit="flashes/s")
        fields["flash_s"] = r.number("flash", 0.2, ge=FRAME_S, unit="s")
        fields["color"] = parse_color(r.raw("color", "white"), lambda m: r.fail("color", m))
        fields["seed"] = r.integer("seed", 0, ge=0)
    r.finish()
    return Effect(**fields)


def read_image(path, fail: Callable[[str], None]) -> np.ndarray:
    """Load a PNG as (H, W, 4) RGBA floats in 0..1.

    Args:
        path: the file.
        fail: raises the located source error with the given message.

    Returns:
        The pixels.
    """
    import matplotlib.image as mpimg

    try:
        img = mpimg.imread(str(path))
    except (OSError, ValueError, SyntaxError) as exc:
        fail(f"cannot read image {str(path)!r}: {exc}")
    img = np.asarray(img, dtype=float)
    if img.dtype.kind in "iu" or img.max() > 1.0 + 1e-9:
        img = img / 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        fail(f"image {str(path)!r} has shape {img.shape}; expected an RGB or RGBA picture")
    if img.shape[2] == 3:
        img = np.concatenate([img, np.ones(img.shape[:2] + (1,))], axis=2)
    return img


def plane_axes(plane: str, orientation_deg: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The show-frame directions of a shape plane's u (right) and v (up) axes after its orientation.

    Args:
        plane: `xy`, `xz` or `yz`.
        orientation_deg: extrinsic x, y, z rotation, degrees.

    Returns:
        (e_u, e_v), each (3,) unit vectors.
    """
    from scipy.spatial.transform import Rotation

    basis = {"xy": ([1, 0, 0], [0, 1, 0]), "xz": ([1, 0, 0], [0, 0, 1]), "yz": ([0, 1, 0], [0, 0, 1])}[plane]
    e_u, e_v = (np.array(b, dtype=float) for b in basis)
    if any(orientation_deg):
        rot = Rotation.from_euler("xyz", orientation_deg, degrees=True)
        e_u, e_v = rot.apply(e_u), rot.apply(e_v)
    return e_u, e_v


@dataclass(frozen=True, eq=False)
class _Field:
    """A formation's colouring, frozen at the moment it is reached."""

    kind: str
    colors: np.ndarray
    """(C, 3) float colour stops (color, gradient)."""
    axis: np.ndarray
    lo: float
    hi: float
    image: Image | None
    uv0: np.ndarray
    """Image: (u, v) of the picture's lower-left corner, m."""
    uv_size: np.ndarray
    """Image: (width, height) it covers, m."""

    def at(self, pos: np.ndarray) -> np.ndarray:
        """Colours (..., 3) float 0..255 at positions (..., 3)."""
        if self.kind == "color":
            return np.broadcast_to(self.colors[0], pos.shape).astype(float)
        if self.kind == "image":
            return _sample_image(self.image, pos, self.uv0, self.uv_size)
        proj = pos @ self.axis
        span = self.hi - self.lo
        u = np.clip((proj - self.lo) / span, 0.0, 1.0) if span > 0 else np.zeros_like(proj)
        if self.kind == "gradient":
            x = np.linspace(0.0, 1.0, len(self.colors))
            return np.stack([np.interp(u, x, self.colors[:, c]) for c in range(3)], axis=-1)
        hsv = np.stack([0.83 * u, np.ones_like(u), np.ones_like(u)], axis=-1)   # rainbow: red through violet
        return _hsv_to_rgb(hsv) * 255.0


def _hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    flat = hsv.reshape(-1, 3)
    out = np.array([colorsys.hsv_to_rgb(*row) for row in flat]) if len(flat) else np.zeros((0, 3))
    return out.reshape(hsv.shape)


def _sample_image(img: Image, pos: np.ndarray, uv0: np.ndarray, size: np.ndarray) -> np.ndarray:
    e_u, e_v = np.asarray(img.e_u), np.asarray(img.e_v)
    u = (pos @ e_u - uv0[0]) / size[0]
    v = (pos @ e_v - uv0[1]) / size[1]
    h, w = img.pixels.shape[:2]
    x = np.clip(u, 0.0, 1.0) * (w - 1)
    y = (1.0 - np.clip(v, 0.0, 1.0)) * (h - 1)
    x0 = np.floor(x).astype(int).clip(0, w - 1)
    y0 = np.floor(y).astype(int).clip(0, h - 1)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    p = img.pixels
    rgba = ((p[y0, x0] * (1 - fx) + p[y0, x1] * fx) * (1 - fy) + (p[y1, x0] * (1 - fx) + p[y1, x1] * fx) * fy)
    outside = ((u < -1e-9) | (u > 1 + 1e-9) | (v < -1e-9) | (v > 1 + 1e-9))[..., None]
    rgb = rgba[..., :3] * rgba[..., 3:4] * 255.0          # transparent: off
    return np.where(outside, 0.0, rgb)


def _field(lights, pos: np.ndarray) -> _Field:
    """Freeze a formation's colouring on its lit drones' positions at arrival."""
    axis = np.asarray(lights.axis, dtype=float)
    proj = pos @ axis if len(pos) else np.zeros(0)
    lo, hi = (float(proj.min()), float(proj.max())) if len(proj) else (0.0, 0.0)
    uv0 = np.zeros(2)
    size = np.ones(2)
    img = getattr(lights, "image", None)
    if lights.kind == "image" and len(pos):
        e_u, e_v = np.asarray(img.e_u), np.asarray(img.e_v)
        u, v = pos @ e_u, pos @ e_v
        box = np.array([u.max() - u.min(), v.max() - v.min()])
        h, w = img.pixels.shape[:2]
        aspect = w / h
        # Fit the picture around the formation with its aspect kept (the formation fills one side).
        width = max(box[0], box[1] * aspect, 1e-6)
        height = width / aspect
        centre = np.array([(u.max() + u.min()) / 2, (v.max() + v.min()) / 2])
        size = np.array([width, height])
        uv0 = centre - size / 2
    return _Field(lights.kind, np.asarray(lights.colors, dtype=float).reshape(-1, 3), axis, lo, hi, img, uv0, size)


def _effect_brightness_and_colour(effect: Effect, t_rel: np.ndarray, base: np.ndarray, u: np.ndarray,
                                  hold_s: float, flashes: list[np.ndarray]) -> np.ndarray:
    """Apply a time effect: base (T, N, 3) at times t_rel (T,) since arrival; u (N,) positions along the chase."""
    if effect.kind == "pulse":
        b = 1.0 - effect.depth * 0.5 * (1.0 - np.cos(2 * math.pi * t_rel / effect.period_s))
        return base * b[:, None, None]
    if effect.kind == "chase":
        # The band's centre sweeps from -width to 1 + width once a period, so it enters and leaves the span.
        w = effect.width
        centre = -w + (1.0 + 2.0 * w) * np.mod(t_rel / effect.period_s, 1.0)
        band = np.clip(1.0 - np.abs(u[None, :] - centre[:, None]) / w, 0.0, 1.0)
        return base * (1.0 - effect.depth + effect.depth * band)[..., None]
    if effect.kind == "ramp":
        dur = effect.duration_s or hold_s
        f = np.clip(t_rel / dur, 0.0, 1.0) if dur > 0 else np.ones_like(t_rel)
        return base + (np.asarray(effect.to, dtype=float) - base) * f[:, None, None]
    # sparkle
    out = base.copy()
    flash = np.asarray(effect.color, dtype=float)
    for i, starts in enumerate(flashes):
        for s in starts:
            k = (t_rel >= s) & (t_rel < s + effect.flash_s)
            if k.any():
                w = 1.0 - (t_rel[k] - s) / effect.flash_s
                out[k, i] = out[k, i] + (flash - out[k, i]) * w[:, None]
    return out


def _sparkle_times(effect: Effect, n: int, duration_s: float) -> list[np.ndarray]:
    """Each drone's flash start times (a Poisson process of `rate_hz`), from the seed; on the LED grid."""
    rng = np.random.default_rng(effect.seed)
    out = []
    for _ in range(n):
        k = rng.poisson(effect.rate_hz * duration_s) if duration_s > 0 else 0
        out.append(np.sort(np.round(rng.uniform(0.0, duration_s, k) / FRAME_S) * FRAME_S))
    return out


def arrival_colors(lights, pos: np.ndarray, parked: np.ndarray) -> np.ndarray:
    """Each drone's colour when the formation is reached (parked drones off).

    Args:
        lights: the formation's `source.Lights`.
        pos: (N, 3) positions at arrival, m.
        parked: (N,) bool, drones parked with lights off.

    Returns:
        (N, 3) uint8.
    """
    out = np.zeros((len(pos), 3))
    lit = ~parked
    if lit.any():
        out[lit] = _field(lights, pos[lit]).at(pos[lit])
        effect = getattr(lights, "effect", None)
        if effect is not None and effect.kind != "sparkle":
            u = _chase_u(effect, pos[lit])
            out[lit] = _effect_brightness_and_colour(effect, np.zeros(1), out[lit][None], u, 1.0, [])[0]
    return np.rint(np.clip(out, 0, 255)).astype(np.uint8)


def _chase_u(effect: Effect, pos: np.ndarray) -> np.ndarray:
    n = len(pos)
    if effect.kind != "chase":
        return np.zeros(n)
    if effect.along is None:
        return np.arange(n) / max(n - 1, 1)
    proj = pos @ np.asarray(effect.along)
    span = proj.max() - proj.min() if n else 0.0
    return (proj - proj.min()) / span if span > 0 else np.zeros(n)


def simplify(t: np.ndarray, c: np.ndarray, tol: float = TOLERANCE_LEVELS) -> np.ndarray:
    """Indices of samples to keep so that linear fades between them stay within `tol` of every sample.

    Args:
        t: (T,) sample times, s.
        c: (T, 3) colours, 0..255 float.
        tol: largest difference per channel, levels.

    Returns:
        (K,) int indices, the first and last included.
    """
    n = len(t)
    if n <= 2:
        return np.arange(n)
    keep = [0]
    i = 0

    def ok(i: int, j: int) -> bool:
        if j - i <= 1:
            return True
        f = ((t[i + 1:j] - t[i]) / (t[j] - t[i]))[:, None]
        line = c[i] + (c[j] - c[i]) * f
        return bool(np.abs(line - c[i + 1:j]).max() <= tol)

    while i < n - 1:
        step = 1
        best = i + 1
        while i + step < n and ok(i, i + step):
            best = i + step
            step *= 2
        lo, hi = best - i, min(step, n - 1 - i + 1)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if i + mid < n and ok(i, i + mid):
                lo = mid
            else:
                hi = mid
        i = i + lo
        keep.append(i)
    return np.array(keep)


def compile_lights(src, positions: Callable[[np.ndarray], np.ndarray], parked: list[np.ndarray],
                   show_end: float) -> tuple[LightTrack, ...]:
    """Every drone's light track for a compiled show.

    Per formation: the colour fades in over `fade` to be full when the
    formation is reached (never earlier than the previous hold's end); then
    a fixed field or a time effect plays through the hold as keys on the LED
    grid; after the last hold the lights fade out over `FADE_OUT_S`.

    Args:
        src: the show source.
        positions: (T,) show times -> (T, N, 3) positions, m.
        parked: per formation, (N,) bool of drones parked with lights off.
        show_end: end of the last hold, s.

    Returns:
        One track per drone.
    """
    n = src.show.n_drones
    keys: list[list[tuple[float, np.ndarray, float]]] = [[] for _ in range(n)]
    for k, f in enumerate(src.formations):
        prev_end = src.formations[k - 1].at_s + src.formations[k - 1].hold_s if k else 0.0
        fade = min(f.lights.fade_s, f.at_s - prev_end)
        pos = positions(np.array([f.at_s]))[0]
        lit = ~parked[k]
        field = _field(f.lights, pos[lit]) if lit.any() else None
        arrive = arrival_colors(f.lights, pos, parked[k]).astype(float)
        for i in range(n):
            keys[i].append((f.at_s - fade, arrive[i], fade))
        effect = getattr(f.lights, "effect", None)
        moving = getattr(f.lights, "fixed", False) and f.lights.kind != "color"
        if f.hold_s <= 0 or field is None or (effect is None and not moving):
            continue
        frames = int(math.floor(f.hold_s / FRAME_S + 1e-9))
        t = f.at_s + np.arange(frames + 1) * FRAME_S
        idx = np.nonzero(lit)[0]
        if moving:
            p = positions(t)[:, idx]
            base = field.at(p)
        else:
            base = np.broadcast_to(arrive[idx], (len(t), len(idx), 3)).astype(float)
            if effect is not None and effect.kind != "sparkle":
                # The arrival colours already carry the effect at t = 0: start from the plain field.
                base = np.broadcast_to(field.at(pos[idx]), (len(t), len(idx), 3)).astype(float)
        if effect is not None:
            flashes = _sparkle_times(effect, n, f.hold_s) if effect.kind == "sparkle" else []
            flashes = [flashes[i] for i in idx] if flashes else []
            base = _effect_brightness_and_colour(effect, t - f.at_s, base, _chase_u(effect, pos[idx]), f.hold_s,
                                                 flashes)
        col = np.clip(base, 0, 255)
        for j, i in enumerate(idx):
            keep = simplify(t, col[:, j])
            for a, b in zip(keep[:-1], keep[1:]):
                keys[i].append((float(t[a]), np.rint(col[b, j]), float(t[b] - t[a])))
    out = []
    for i in range(n):
        ks = keys[i] + [(show_end, np.zeros(3), FADE_OUT_S)]
        out.append(LightTrack(np.array([k[0] for k in ks]), np.array([k[1] for k in ks]).astype(np.uint8),
                              np.array([k[2] for k in ks])))
    return tuple(out)
