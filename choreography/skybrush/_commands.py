"""The Skybrush subcommands: `export-skyc`, `export-skyb`, and `.skyc` / `.skyb` handling for `compile`,
`inspect` and `export-csv` (those dispatch here by file type).

Only argparse is imported at module level.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

USER_ERRORS: tuple[type[Exception], ...] = ()


def register(sub: argparse._SubParsersAction) -> None:
    """Add the Skybrush subcommands to the `nightshow` parser."""
    p = sub.add_parser("export-skyc", help="write a compiled show as a Skybrush .skyc (Live, Viewer)")
    p.add_argument("show", help="compiled .nshow file")
    p.add_argument("-o", "--output", required=True, help=".skyc file to write")
    p.set_defaults(handler=cmd_export_skyc)

    p = sub.add_parser("export-skyb", help="write one Skybrush .skyb (version 2, CRC) per drone")
    p.add_argument("show", help="compiled .nshow file")
    p.add_argument("directory", help="output directory (created if missing)")
    p.set_defaults(handler=cmd_export_skyb)


def is_skyc(path: str) -> bool:
    """Whether a path names a Skybrush compiled show."""
    return str(path).lower().endswith(".skyc")


def is_skyb(path: str) -> bool:
    """Whether a path names a Skybrush binary show file, or a directory holding some."""
    p = Path(path)
    return p.suffix.lower() == ".skyb" or (p.is_dir() and any(p.glob("*.skyb")))


def compile_skyc(args: argparse.Namespace) -> int:
    """`nightshow compile SHOW.skyc -o OUT.nshow`: import, validate, write."""
    from ..showfile import write_show
    from .convert import import_skyc
    from .skyc import decode_skyc
    from .errors import SkybrushFormatError

    t0 = time.perf_counter()
    try:
        data = Path(args.source).read_bytes()
    except OSError as exc:
        raise SkybrushFormatError(f"{args.source}: cannot read: {exc.strerror or exc}") from exc
    sky = decode_skyc(data, args.source)
    result = import_skyc(sky, args.source, hashlib.sha256(data).hexdigest(), force=args.force)
    show = result.show
    write_show(show, args.output)
    from .._commands import print_result

    print(f"imported {args.source} -> {args.output} in {time.perf_counter() - t0:.2f} s")
    extra = []
    if show.cues:
        extra.append(f"cues: {', '.join(f'{c.name} {c.t_s:.2f} s' for c in show.cues)}")
    if show.music is not None:
        extra.append(f"music: {show.music.file_name} ({len(show.music.data)} bytes) from t={show.music.offset_s:.2f} s")
    return print_result(show, tuple(extra))


def cmd_export_skyc(args: argparse.Namespace) -> int:
    """`nightshow export-skyc SHOW.nshow -o OUT.skyc`."""
    from ..cli import output_file
    from ..showfile import read_show, write_atomic
    from .convert import export_skyc
    from .skyc import encode_skyc

    output_file(args.output, "show.skyc")
    show = read_show(args.show)
    sky, report = export_skyc(show)
    data = encode_skyc(sky)
    write_atomic(Path(args.output), data)
    print(f"wrote {args.output}: {show.n_drones} drones, {show.duration_s:.1f} s, {len(data)} bytes"
          + (f", music {show.music.file_name}" if show.music else "") + (f", {len(show.cues)} cues" if show.cues else ""))
    print(f"  {report.summary()}")
    return 0


def cmd_export_skyb(args: argparse.Namespace) -> int:
    """`nightshow export-skyb SHOW.nshow DIR`: all files appear together or none do."""
    from ..cli import output_directory
    from ..showfile import read_show
    from .convert import export_skyb

    output_directory(args.directory)
    show = read_show(args.show)
    files, report = export_skyb(show)
    out = Path(args.directory)
    out.mkdir(parents=True, exist_ok=True)
    width = max(2, len(str(show.n_drones)))
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=out))
    try:
        for i, data in enumerate(files):
            (tmp / f"drone_{i + 1:0{width}d}.skyb").write_bytes(data)
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    sizes = [len(d) for d in files]
    print(f"wrote {len(files)} files drone_{1:0{width}d}.skyb .. drone_{len(files):0{width}d}.skyb to {out} "
          f"(version 2 with CRC32; {min(sizes)}-{max(sizes)} bytes each)")
    print(f"  {report.summary()}")
    return 0


def _skyb_files(path: str) -> list[Path]:
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.skyb"))
        if not files:
            from .errors import SkybrushFormatError
            raise SkybrushFormatError(f"{path}: no .skyb files in this directory")
        return files
    return [p]


def inspect_skyb(args: argparse.Namespace) -> int:
    """`nightshow inspect FILE.skyb`: every block decoded."""
    import numpy as np

    from .bytecode import disassemble, run_program
    from .skyb import BLOCK_NAMES, RTH_ACTIONS, read_skyb

    for path in _skyb_files(args.show):
        f = read_skyb(path)
        crc = {True: "CRC32 ok", None: "no CRC"}[f.crc_ok]
        print(f"file        {path} (skyb version {f.version}, features 0x{f.features:02x}, {crc})")
        print("blocks      " + ", ".join(f"{BLOCK_NAMES.get(b.type, f'type {b.type}')} ({len(b.body)} B)"
                                          for b in f.blocks))
        tr = f.trajectory
        if tr is not None:
            kinds = {1: 0, 2: 0, 4: 0, 8: 0}
            for row in tr.encodings:
                kinds[int(max(row[:3]))] += 1
            dur = tr.duration_total_ms / 1000
            pos = tr.sample(np.linspace(0, dur, 2001))[0] if len(tr.start_ms) else tr.start_mm[None]
            lo, hi = pos.min(axis=0) / 1000, pos.max(axis=0) / 1000
            print(f"trajectory  {len(tr.start_ms)} segments over {dur:.3f} s (scale {tr.scale} mm; "
                  f"{kinds[1]} constant, {kinds[2]} linear, {kinds[4]} cubic, {kinds[8]} degree-7"
                  f"{'; yaw' if tr.use_yaw else ''})")
            print(f"            start ({', '.join(f'{v / 1000:.3f}' for v in tr.start_mm)}) m, end "
                  f"({', '.join(f'{v / 1000:.3f}' for v in tr.end_mm)}) m; spans x {lo[0]:.2f}..{hi[0]:.2f}, "
                  f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f} m")
        if f.light_program is not None:
            tl = run_program(f.light_program, horizon_ms=int((tr.duration_total_ms if tr else 0) + 3600_000),
                             name="lights")
            ins = disassemble(f.light_program)
            print(f"lights      {len(f.light_program)} bytes, {len(ins)} commands, {len(tl.t_ms)} colour changes"
                  + (f", ends at {tl.end_ms / 1000:.2f} s" if tl.end_ms is not None else ", runs past the horizon"))
            show = ins if args.all else ins[:8]
            for i in show:
                print(f"            {i.describe()}")
            if len(show) < len(ins):
                print(f"            ... {len(ins) - len(show)} more commands (--all lists them)")
            for nt in tl.notes:
                print(f"            note: {nt}")
        if f.rth_plan is not None:
            r = f.rth_plan
            acc = "none" if not np.isfinite(r.max_accel_mmps2) else f"{r.max_accel_mmps2 / 1000:g} m/s^2"
            print(f"rth plan    {len(r.points_mm)} points, {len(r.entries)} entries, acceleration {acc}")
            for k, p in enumerate(r.points_mm):
                print(f"            point {k}: ({', '.join(f'{v / 1000:.3f}' for v in p)}) m")
            shown = r.entries if args.all else r.entries[:8]
            for e in shown:
                text = f"up to t={e.time_s} s: {RTH_ACTIONS.get(e.action, e.action)}"
                if e.action != 1:
                    text += f" point {e.target} in {e.duration_s} s"
                if e.action == 3:
                    text += (f" at {e.arrival_altitude_mm / 1000:.2f} m, neck {e.pre_neck_mm / 1000:+.2f} m "
                             f"in {e.pre_neck_s} s")
                if e.pre_delay_s or e.post_delay_s:
                    text += f", delays {e.pre_delay_s} s / {e.post_delay_s} s"
                print(f"            {text}")
            if len(shown) < len(r.entries):
                print(f"            ... {len(r.entries) - len(shown)} more entries (--all lists them)")
        if f.events:
            print(f"events      {len(f.events)}: " + ", ".join(
                f"{e.time_ms / 1000:.2f} s pyro {e.subtype} {'off' if e.payload == 0xFFFFFFFF else 'on'}"
                for e in f.events[:8]) + (" ..." if len(f.events) > 8 else ""))
        if f.yaw_control is not None:
            auto, off, deltas = f.yaw_control
            print(f"yaw         {'auto, ' if auto else ''}offset {off / 10:g} deg, {len(deltas)} setpoints "
                  "(kept out: nightshow flies a fixed heading)")
        for c in f.comments:
            print(f"comment     {c}")
        print()
    return 0


def export_csv_skyb(args: argparse.Namespace) -> int:
    """`nightshow export-csv FILE.skyb|DIR DIR`: one drone_NN.csv per .skyb, sampled as the library samples it."""
    import numpy as np

    from .._commands import CSV_HEADER
    from .bytecode import run_program
    from .skyb import read_skyb

    files = _skyb_files(args.show)
    rate = 50.0
    out = Path(args.directory)
    out.mkdir(parents=True, exist_ok=True)
    width = max(2, len(str(len(files))))
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=out))
    counts = []
    try:
        for i, path in enumerate(files):
            f = read_skyb(path)
            tr = f.trajectory
            end_ms = tr.duration_total_ms if tr is not None else 0
            n = int(np.ceil(end_ms / 1000 * rate - 1e-9)) + 1
            t = np.arange(n) / rate
            if tr is not None:
                p, v, a = (x / 1000.0 for x in tr.sample(t))
            else:
                p = v = a = np.zeros((n, 3))
            if f.light_program is not None:
                rgb = run_program(f.light_program, horizon_ms=end_ms + 1).color_at(np.rint(t * 1000).astype(np.int64))
            else:
                rgb = np.zeros((n, 3), dtype=int)
            body = np.column_stack([t, p, v, a, rgb])
            fmt = ["%.4f"] + ["%.6f"] * 9 + ["%d"] * 3
            np.savetxt(tmp / f"drone_{i + 1:0{width}d}.csv", body, fmt=fmt, delimiter=",", header=CSV_HEADER,
                       comments="")
            counts.append(n)
        for f_ in sorted(tmp.iterdir()):
            os.replace(f_, out / f_.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {len(files)} files drone_{1:0{width}d}.csv .. drone_{len(files):0{width}d}.csv to {out} "
          f"({min(counts)}-{max(counts)} samples each at {rate:g} Hz)")
    return 0
