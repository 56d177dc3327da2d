"""Read and write the `.nshow` archive: a deterministic zip with a SHA-256 manifest.

Members, in this order:

- `show.json`: everything but the arrays, keys sorted (format version, name,
  source hash, origin, limits, geofence, segments, formations, per-drone index
  into the arrays, validation summary, `networks`: one range list of drones per
  link network, e.g. ["1-254", "255-300"]; a file without it reads as the
  default blocks of 254, `showfile.networks`).
- `trajectories.npz`: `breaks` (sum K_i + 1,) and `coeffs` (6, sum K_i, 3), the
  drones' pieces concatenated; drone i owns pieces
  ``traj_index[i][0] : traj_index[i][0] + traj_index[i][1]``.
- `lights.npz`: `t`, `rgb`, `fade` concatenated the same way (`light_index`).
- `contingency.npz`: the contingency plan's arrays (`showfile.plan`): `leg_breaks`
  and `leg_coeffs` (4, sum P) of every route leg's shared progress, and
  `waypoints` (sum N x (L+1), 3) of every shape, each concatenated in the
  order of `show.json`'s `contingency.shapes` (each shape's legs in order).
- `music` (only when the show has a soundtrack): the audio file's bytes;
  its name, offset and type are in `show.json`.
- `MANIFEST`: one line ``<sha256>  <member>`` per member above.

Coefficients are stored with the largest count any drone uses (6 for a
compiled show; up to 8 for an imported Skybrush show), lower-order pieces
padded with leading zeros, which changes no value.

Every zip entry carries a fixed timestamp and permissions, so the same show
gives the same bytes. A member whose digest differs from the manifest, a
missing or extra member, or an unknown format version is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..errors import ShowFileError
from .model import (FORMAT_VERSION, POLY_ORDER, Cue, Encounter, Environment, FormationTiming, Geofence, LightTrack,
                    Limits, Music, Origin, Segments, Show, Trajectory, Validation)
from .networks import networks_from_spec
from .plan import ContingencyPlan, DescentRisk, PlanWindow, RouteDeparture, RouteLeg, RouteShape, ScenarioResult

_MEMBERS = ("show.json", "trajectories.npz", "lights.npz", "contingency.npz")
_EPOCH = (1980, 1, 1, 0, 0, 0)


def encode_show(show: Show) -> bytes:
    """Serialise a show to the bytes of a `.nshow` archive (deterministic).

    Args:
        show: the compiled show.

    Returns:
        The archive bytes.
    """
    traj_index, breaks, coeffs = [], [], []
    offset = 0
    order = max([POLY_ORDER] + [tr.coeffs.shape[0] for tr in show.trajectories])
    for tr in show.trajectories:
        k = tr.coeffs.shape[1]
        traj_index.append([offset, k])
        breaks.append(tr.breaks)
        pad = order - tr.coeffs.shape[0]
        coeffs.append(np.concatenate([np.zeros((pad,) + tr.coeffs.shape[1:]), tr.coeffs]) if pad else tr.coeffs)
        offset += k
    light_index, lt, lrgb, lfade = [], [], [], []
    offset = 0
    for lt_track in show.lights:
        m = len(lt_track.t_s)
        light_index.append([offset, m])
        lt.append(lt_track.t_s)
        lrgb.append(lt_track.rgb)
        lfade.append(lt_track.fade_s)
        offset += m
    # Breaks are stored per drone (K_i + 1 each), so their offsets differ from the pieces'.
    meta = {
        "format_version": show.format_version,
        "name": show.name,
        "source_sha256": show.source_sha256,
        "origin": dataclasses.asdict(show.origin),
        "heading_deg": show.heading_deg,
        "rate_hz": show.rate_hz,
        "limits": dataclasses.asdict(show.limits),
        "geofence": {k: (list(v) if v is not None else None) for k, v in dataclasses.asdict(show.geofence).items()},
        "environment": dataclasses.asdict(show.environment),
        "min_separation_m": show.min_separation_m,
        "min_altitude_m": show.min_altitude_m,
        "takeoff_altitude_m": show.takeoff_altitude_m,
        "placement_error_m": show.placement_error_m,
        "n_drones": show.n_drones,
        "home": np.asarray(show.home, dtype=float).tolist(),
        "segments": dataclasses.asdict(show.segments),
        "formations": [dataclasses.asdict(f) for f in show.formations],
        "traj_index": traj_index,
        "light_index": light_index,
        "validation": _validation_to_json(show.validation),
        "networks": list(show.networks.spec()),
    }
    plan_meta, plan_arrays = _plan_to_json(show.contingency)
    meta["contingency"] = plan_meta
    if show.cues:
        meta["cues"] = [dataclasses.asdict(c) for c in show.cues]
    if show.music is not None:
        meta["music"] = {"file_name": show.music.file_name, "offset_s": show.music.offset_s,
                         "media_type": show.music.media_type}
    members = {
        "show.json": (json.dumps(meta, sort_keys=True, indent=1) + "\n").encode(),
        "trajectories.npz": _npz({
            "breaks": np.concatenate(breaks) if breaks else np.zeros(0),
            "coeffs": np.concatenate(coeffs, axis=1) if coeffs else np.zeros((POLY_ORDER, 0, 3)),
        }),
        "lights.npz": _npz({
            "t": np.concatenate(lt).astype(float) if lt else np.zeros(0),
            "rgb": np.concatenate(lrgb).astype(np.uint8) if lrgb else np.zeros((0, 3), np.uint8),
            "fade": np.concatenate(lfade).astype(float) if lfade else np.zeros(0),
        }),
        "contingency.npz": _npz(plan_arrays),
    }
    if show.music is not None:
        members["music"] = show.music.data
    manifest = "".join(f"{hashlib.sha256(members[n]).hexdigest()}  {n}\n" for n in members)
    members["MANIFEST"] = manifest.encode()
    return deterministic_zip(members)


def decode_show(data: bytes, name: str = "<show>") -> Show:
    """Parse and verify the bytes of a `.nshow` archive.

    Args:
        data: archive bytes.
        name: file name for messages.

    Returns:
        The show.

    Raises:
        ShowFileError: unreadable, tampered, or of an unknown version.
    """
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        contents = {info.filename: zf.read(info) for info in zf.infolist()}
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError) as exc:
        raise ShowFileError(f"{name}: not a compiled show archive ({exc})") from exc
    expected = set(_MEMBERS) | {"MANIFEST"}
    if "music" in contents:
        expected.add("music")
    if set(contents) != expected:
        missing = sorted(expected - set(contents))
        extra = sorted(set(contents) - expected)
        raise ShowFileError(f"{name}: refused: members differ from a compiled show"
                            + (f"; missing {', '.join(missing)}" if missing else "")
                            + (f"; unexpected {', '.join(extra)}" if extra else ""))
    manifest = {}
    for line in contents["MANIFEST"].decode(errors="replace").splitlines():
        digest, _, member = line.partition("  ")
        manifest[member] = digest
    if set(manifest) - set(contents):
        raise ShowFileError(f"{name}: refused: MANIFEST lists {', '.join(sorted(set(manifest) - set(contents)))}, "
                            "which the archive lacks")
    for member in sorted(expected - {"MANIFEST"}):
        if manifest.get(member) != hashlib.sha256(contents[member]).hexdigest():
            raise ShowFileError(f"{name}: refused: {member} does not match its SHA-256 in MANIFEST "
                                "(the file was modified or damaged); compile the show again")
    try:
        meta = json.loads(contents["show.json"])
        version = meta.get("format_version")
        if version == 1:
            raise ShowFileError(f"{name}: format version 1 is not supported: it was compiled before shows carried "
                                f"their contingency plan (this nightshow reads version {FORMAT_VERSION}); compile "
                                "the show again")
        if version != FORMAT_VERSION:
            raise ShowFileError(f"{name}: format version {version!r} is not supported "
                                f"(this nightshow reads version {FORMAT_VERSION})")
        with np.load(io.BytesIO(contents["trajectories.npz"]), allow_pickle=False) as tz:
            breaks_all, coeffs_all = tz["breaks"], tz["coeffs"]
        with np.load(io.BytesIO(contents["lights.npz"]), allow_pickle=False) as lz:
            l_t, l_rgb, l_fade = lz["t"], lz["rgb"], lz["fade"]
        trajectories = []
        b_off = 0
        for off, k in meta["traj_index"]:
            trajectories.append(Trajectory(breaks_all[b_off:b_off + k + 1].copy(),
                                           coeffs_all[:, off:off + k, :].copy()))
            b_off += k + 1
        lights = tuple(LightTrack(l_t[o:o + m].copy(), l_rgb[o:o + m].copy(), l_fade[o:o + m].copy())
                       for o, m in meta["light_index"])
        with np.load(io.BytesIO(contents["contingency.npz"]), allow_pickle=False) as cz:
            plan = _plan_from_json(meta["contingency"], {k: cz[k] for k in cz.files}, len(trajectories))
        return Show(
            name=meta["name"],
            source_sha256=meta["source_sha256"],
            origin=Origin(**meta["origin"]),
            heading_deg=meta["heading_deg"],
            rate_hz=meta["rate_hz"],
            limits=Limits(**meta["limits"]),
            geofence=Geofence(**{k: (tuple(v) if v is not None else None) for k, v in meta["geofence"].items()}),
            environment=Environment(**meta["environment"]),
            min_separation_m=meta["min_separation_m"],
            min_altitude_m=meta["min_altitude_m"],
            takeoff_altitude_m=meta["takeoff_altitude_m"],
            home=np.asarray(meta["home"], dtype=float).reshape(-1, 3),
            segments=Segments(**meta["segments"]),
            formations=tuple(FormationTiming(**f) for f in meta["formations"]),
            trajectories=tuple(trajectories),
            lights=lights,
            validation=_validation_from_json(meta["validation"]),
            contingency=plan,
            format_version=version,
            cues=tuple(Cue(**c) for c in meta.get("cues", ())),
            music=_music_from_json(meta, contents, name),
            placement_error_m=float(meta.get("placement_error_m", 0.3)),
            networks=_networks_from_json(meta, len(trajectories), name),
        )
    except ShowFileError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ShowFileError(f"{name}: refused: inconsistent contents ({type(exc).__name__}: {exc})") from exc


def write_show(show: Show, path: str | Path) -> None:
    """Write a show atomically: to a temporary file beside `path`, then rename.

    Args:
        show: the compiled show.
        path: destination `.nshow` file; its directory is created if missing.
    """
    data = encode_show(show)
    write_atomic(Path(path), data)


def write_atomic(path: Path, data: bytes) -> None:
    """Write bytes to `path` through a temporary file and a rename (no half-written file).

    Args:
        path: destination; its directory is created if missing.
        data: the bytes.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def read_show(path: str | Path) -> Show:
    """Read and verify a `.nshow` file.

    Args:
        path: the archive.

    Returns:
        The show.

    Raises:
        ShowFileError: missing, unreadable, tampered or of an unknown version.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ShowFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return decode_show(data, str(path))


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    """An `.npz` (readable by `numpy.load`) with fixed zip timestamps."""
    members = {}
    for key in sorted(arrays):
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.ascontiguousarray(arrays[key]), allow_pickle=False)
        members[f"{key}.npy"] = buf.getvalue()
    return deterministic_zip(members)


def deterministic_zip(members: dict[str, bytes]) -> bytes:
    """A zip of the members in the given order, with fixed timestamps and permissions (same input, same bytes).

    Args:
        members: name -> bytes.

    Returns:
        The archive bytes.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, payload in members.items():
            info = zipfile.ZipInfo(name, date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, payload, compresslevel=6)
    return buf.getvalue()


def _networks_from_json(meta: dict, n_drones: int, name: str):
    """The stored network mapping; a file written before shows carried one gets the default blocks of 254."""
    try:
        return networks_from_spec(meta.get("networks"), n_drones)
    except (TypeError, ValueError) as exc:
        raise ShowFileError(f"{name}: refused: networks in show.json are inconsistent ({exc}); compile the show "
                            "again") from None


def _music_from_json(meta: dict, contents: dict[str, bytes], name: str) -> Music | None:
    m = meta.get("music")
    if m is None:
        if "music" in contents:
            raise ShowFileError(f"{name}: refused: a music member without its entry in show.json")
        return None
    if "music" not in contents:
        raise ShowFileError(f"{name}: refused: show.json names music {m.get('file_name')!r} but the archive lacks it")
    return Music(m["file_name"], float(m["offset_s"]), contents["music"], m.get("media_type", "audio/mpeg"))


def _validation_to_json(v: Validation) -> dict:
    out = dataclasses.asdict(v)
    out["closest"] = [dataclasses.asdict(e) for e in v.closest]
    out["bounds_min_m"] = list(v.bounds_min_m)
    out["bounds_max_m"] = list(v.bounds_max_m)
    out["failures"] = list(v.failures)
    out["notes"] = list(v.notes)
    return out


def _validation_from_json(d: dict) -> Validation:
    d = dict(d)
    d["closest"] = tuple(Encounter(**e) for e in d["closest"])
    d["bounds_min_m"] = tuple(d["bounds_min_m"])
    d["bounds_max_m"] = tuple(d["bounds_max_m"])
    d["failures"] = tuple(d["failures"])
    d["notes"] = tuple(d["notes"])
    return Validation(**d)


def _plan_to_json(plan: ContingencyPlan | None) -> tuple[dict | None, dict[str, np.ndarray]]:
    """The plan as show.json's `contingency` entry and the arrays of contingency.npz."""
    if plan is None:
        return None, {"leg_breaks": np.zeros(0), "leg_coeffs": np.zeros((4, 0)), "waypoints": np.zeros((0, 3)),
                      "offsets": np.zeros((0, 3)), "return_picks": np.zeros((0, 0), np.int32),
                      "landing_picks": np.zeros((0, 0), np.int32)}
    breaks, coeffs, points, offsets, shapes = [], [], [], [], []
    for sh in plan.shapes:
        legs = []
        for leg in sh.legs:
            legs.append({"name": leg.name, "t0_s": leg.t0_s, "pieces": int(leg.coeffs.shape[1])})
            breaks.append(leg.breaks)
            coeffs.append(leg.coeffs)
        points.append(sh.waypoints.reshape(-1, 3))
        offsets.append(sh.offsets)
        shapes.append({"kind": sh.kind, "glide_s": sh.glide_s, "join_s": sh.join_s, "land_leg": sh.land_leg,
                       "legs": legs, "waypoints": int(sh.waypoints.shape[1])})
    meta = {
        "separation_m": plan.separation_m,
        "window_s": plan.window_s,
        "descent_speed_mps": plan.descent_speed_mps,
        "descent_drift_mps": plan.descent_drift_mps,
        "descent_resolution_s": plan.descent_resolution_s,
        "departures": [[d.kind, d.depart_s, d.shape] for d in plan.departures],
        "return_windows": [[w.abort_from_s, w.abort_to_s] for w in plan.return_windows],
        "landing_windows": [[w.abort_from_s, w.abort_to_s] for w in plan.landing_windows],
        "shapes": shapes,
        # JSON has no infinity: a scenario in which no pair ever came near stores null.
        "results": [{**dataclasses.asdict(r), "distance_m": r.distance_m if math.isfinite(r.distance_m) else None}
                    for r in plan.results],
        "descent_risk": [[r.drone, r.from_s, r.to_s, r.closest_m, r.other] for r in plan.descent_risk],
    }
    arrays = {
        "leg_breaks": np.concatenate(breaks).astype(float) if breaks else np.zeros(0),
        "leg_coeffs": np.concatenate(coeffs, axis=1).astype(float) if coeffs else np.zeros((4, 0)),
        "waypoints": np.concatenate(points).astype(float) if points else np.zeros((0, 3)),
        "offsets": np.concatenate(offsets).astype(float) if offsets else np.zeros((0, 3)),
        "return_picks": np.stack([w.picks for w in plan.return_windows]).astype(np.int32),
        "landing_picks": np.stack([w.picks for w in plan.landing_windows]).astype(np.int32),
    }
    return meta, arrays


def _plan_from_json(meta: dict | None, arrays: dict[str, np.ndarray], n_drones: int) -> ContingencyPlan | None:
    if meta is None:
        return None
    b_all, c_all, w_all, o_all = arrays["leg_breaks"], arrays["leg_coeffs"], arrays["waypoints"], arrays["offsets"]
    shapes = []
    b_off = c_off = w_off = o_off = 0
    for sh in meta["shapes"]:
        legs = []
        for leg in sh["legs"]:
            p = int(leg["pieces"])
            if p < 1:
                raise ValueError(f"a route leg has {p} pieces")
            legs.append(RouteLeg(str(leg["name"]), float(leg["t0_s"]), b_all[b_off:b_off + p + 1].copy(),
                                 c_all[:, c_off:c_off + p].copy()))
            b_off += p + 1
            c_off += p
        m = int(sh["waypoints"])
        if m != len(legs) + 1:
            raise ValueError(f"a route shape has {m} waypoints per drone for {len(legs)} legs")
        wp = w_all[w_off:w_off + n_drones * m]
        if len(wp) != n_drones * m:
            raise ValueError("contingency waypoints are missing")
        w_off += n_drones * m
        off = o_all[o_off:o_off + n_drones]
        if len(off) != n_drones:
            raise ValueError("contingency offsets are missing")
        o_off += n_drones
        shapes.append(RouteShape(str(sh["kind"]), float(sh["glide_s"]), off.copy(), float(sh["join_s"]), tuple(legs),
                                 wp.reshape(n_drones, m, 3).copy(), int(sh["land_leg"])))
    if b_off != len(b_all) or c_off != c_all.shape[1] or w_off != len(w_all) or o_off != len(o_all):
        raise ValueError("contingency arrays do not match their index")
    departures = tuple(RouteDeparture(str(k), float(d), int(s)) for k, d, s in meta["departures"])
    if any(not 0 <= d.shape < len(shapes) for d in departures):
        raise ValueError("a contingency departure names a route shape that is not there")
    tables = {}
    for kind in ("return", "landing"):
        picks = arrays[f"{kind}_picks"]
        spans = meta[f"{kind}_windows"]
        if not spans or picks.shape != (len(spans), n_drones):
            raise ValueError(f"the contingency plan's {kind} windows and their picks do not match")
        if picks.min() < 0 or picks.max() >= len(departures):
            raise ValueError("a contingency window picks a departure that is not there")
        tables[kind] = tuple(PlanWindow(float(a), float(b), picks[k].astype(int).copy())
                             for k, (a, b) in enumerate(spans))
    return ContingencyPlan(
        separation_m=float(meta["separation_m"]),
        window_s=float(meta["window_s"]),
        descent_speed_mps=float(meta["descent_speed_mps"]),
        descent_drift_mps=float(meta["descent_drift_mps"]),
        departures=departures,
        return_windows=tables["return"],
        landing_windows=tables["landing"],
        shapes=tuple(shapes),
        results=tuple(ScenarioResult(**{**r, "distance_m": math.inf if r["distance_m"] is None else r["distance_m"]})
                      for r in meta["results"]),
        descent_risk=tuple(DescentRisk(int(d), float(a), float(b), float(c), int(o))
                           for d, a, b, c, o in meta["descent_risk"]),
        descent_resolution_s=float(meta["descent_resolution_s"]),
    )
