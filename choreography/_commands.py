"""The choreography subcommands: `compile`, `inspect`, `export-csv`.

Only argparse is imported at module level; the work is imported when a
command runs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


USER_ERRORS: tuple[type[Exception], ...] = ()
"""Errors (besides `ShowError`) the CLI prints as one line with exit status 2."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add this package's subcommands to the `nightshow` parser."""
    p = sub.add_parser("compile", help="compile a show source (.toml) or import a Skybrush .skyc into a checked "
                                       ".nshow file")
    p.add_argument("source", help="show source, e.g. shows/singapore16.toml, or a Skybrush show.skyc")
    p.add_argument("-o", "--output", required=True, help="compiled show to write, e.g. build/show.nshow")
    p.add_argument("--force", action="store_true",
                   help="write the show even when a hard check fails (it is marked invalid)")
    p.set_defaults(handler=cmd_compile)

    p = sub.add_parser("validate", help="re-check a compiled show; exit 0 when every check passes, 1 otherwise")
    p.add_argument("show", help="compiled .nshow file")
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("report", help="write a self-contained HTML validation report")
    p.add_argument("show", help="compiled .nshow file")
    p.add_argument("-o", "--output", required=True, help="HTML file to write, e.g. build/show-report.html")
    p.set_defaults(handler=cmd_report)

    p = sub.add_parser("inspect", help="summarise a compiled show, or decode a Skybrush .skyb")
    p.add_argument("show", help="compiled .nshow file, or a .skyb file (or a directory of them)")
    p.add_argument("--all", action="store_true", help="list every drone (every command and entry of a .skyb)")
    p.set_defaults(handler=cmd_inspect)

    p = sub.add_parser("export-csv", help="write one drone_NN.csv per drone at show.rate (50 Hz for .skyb)")
    p.add_argument("show", help="compiled .nshow file, or a .skyb file (or a directory of them)")
    p.add_argument("directory", help="output directory (created if missing)")
    p.set_defaults(handler=cmd_export_csv)


def cmd_compile(args: argparse.Namespace) -> int:
    """`nightshow compile SOURCE -o OUT`."""
    from .cli import ProgressBar, output_file
    from .compile import compile_show
    from .showfile import write_show
    from .source import parse_show

    from .skybrush._commands import compile_skyc, is_skyc

    output_file(args.output)
    if is_skyc(args.source):
        return compile_skyc(args)
    t0 = time.perf_counter()
    src = parse_show(args.source)
    bar = ProgressBar()
    try:
        show = compile_show(src, bar, force=args.force)
    finally:
        bar.close()
    write_show(show, args.output)
    elapsed = time.perf_counter() - t0
    print(f"compiled {args.source} -> {args.output} in {elapsed:.2f} s")
    return print_result(show)


def print_result(show, extra: tuple[str, ...] = ()) -> int:
    """Print a written show's summary, its notes and the verdict; the exit status (1: written with --force).

    Args:
        show: the compiled show.
        extra: lines printed after the summary, before the notes.
    """
    for line in summary_lines(show) + list(extra):
        print(f"  {line}")
    for note in show.validation.notes:
        print(f"  note: {note}")
    if show.validation.passed:
        print("validation: PASSED")
        return 0
    print("validation: FAILED (written because of --force; the file is marked invalid)")
    for f in show.validation.failures:
        print(f"  {f}")
    return 1


def cmd_validate(args: argparse.Namespace) -> int:
    """`nightshow validate FILE`: exit 0 when every hard check passes, else 1 with one line per failure."""
    from .report import analyse_show
    from .showfile import read_show

    show = read_show(args.show)
    report = analyse_show(show)
    for c in report.checks:
        mark = "info" if c.info else ("ok  " if c.passed else ("FAIL" if c.hard else "warn"))
        print(f"{mark} {c.name}: {c.summary}")
    if not show.validation.passed:
        print("FAIL compiled with --force: the file is marked invalid")
    if report.passed and show.validation.passed:
        print("validation: PASSED")
        return 0
    for line in report.failures() + ([] if show.validation.passed else ["the file is marked invalid (--force)"]):
        print(f"nightshow: {args.show}: {line}", file=sys.stderr)
    return 1


def cmd_report(args: argparse.Namespace) -> int:
    """`nightshow report FILE -o OUT.html`."""
    from .cli import output_file
    from .report import analyse_show
    from .report_html import render_html
    from .showfile import read_show, write_atomic

    output_file(args.output, "show-report.html")
    show = read_show(args.show)
    report = analyse_show(show)
    write_atomic(Path(args.output), render_html(show, report).encode())
    print(f"wrote {args.output}: {'PASSED' if report.passed else 'FAILED'}, "
          f"{sum(c.passed for c in report.checks)} of {len(report.checks)} checks pass")
    return 0


def summary_lines(show) -> list[str]:
    """The validation summary of a compiled show as printable lines."""
    v = show.validation
    lim = show.limits
    seg = show.segments
    body = (f"{len(show.formations)} formations" if show.formations else "imported")
    middle = "formations" if show.formations else "airborne"
    lines = [f"{show.n_drones} drones, {seg.end_s:.1f} s, {body} "
             f"(take-off until {seg.takeoff_end_s:.1f} s, {middle} {seg.show_start_s:.1f}-{seg.show_end_s:.1f} s, "
             f"landing from {seg.landing_start_s:.1f} s)"]
    if v.closest:
        e = v.closest[0]
        lines.append(f"min separation {e.distance_m:.2f} m (required {v.min_separation_m:.2f}) between drones "
                     f"{e.drone_a} and {e.drone_b} at t={e.t_s:.2f} s ({e.phase})")
    lines.append(f"peak speed xy {v.peak_speed_xy_mps:.2f}/{lim.max_speed_xy_mps:g} m/s, up "
                 f"{v.peak_speed_up_mps:.2f}/{lim.max_speed_up_mps:g}, down {v.peak_speed_down_mps:.2f}/"
                 f"{lim.max_speed_down_mps:g}; accel {v.peak_accel_mps2:.2f}/{lim.max_accel_mps2:g} m/s^2; "
                 f"jerk {v.peak_jerk_mps3:.2f}/{lim.max_jerk_mps3:g} m/s^3")
    lo = [round(x, 6) + 0.0 for x in v.bounds_min_m]  # no "-0.0" for a landed drone
    hi = [round(x, 6) + 0.0 for x in v.bounds_max_m]
    lines.append(f"altitude >= {v.min_altitude_m:.2f} m between take-off and landing "
                 f"(required {show.min_altitude_m:g}); paths span x {lo[0]:.1f}..{hi[0]:.1f}, "
                 f"y {lo[1]:.1f}..{hi[1]:.1f}, z {lo[2]:.1f}..{hi[2]:.1f} m "
                 f"(zone {list(show.geofence.performance_m)})")
    lines.append(f"flight time {v.flight_time_s:.1f} s of {lim.endurance_s:g} s endurance "
                 f"({100 * v.flight_time_s / lim.endurance_s:.0f}%)")
    plan = show.contingency
    if plan is not None:
        lines.append(f"contingency plan: {len(plan.return_windows)} return-home and {len(plan.landing_windows)} "
                     f"safety-landing windows, {len(plan.shapes)} route shapes, proven to "
                     f"{plan.separation_m:g} m; longest wait "
                     f"{plan.max_delay_s('return'):.1f} s / {plan.max_delay_s('landing'):.1f} s")
        # The same figures and words as `validate` (which proves them again from the file).
        lines += [f"contingency: {r.scenario}: {r.summary(plan.separation_m)}" for r in plan.results]
        drones = len({r.drone for r in plan.descent_risk})
        lines.append(f"safety descending: {len(plan.descent_risk)} stretch(es) over {drones} drone(s) not proven clear "
                     f"(residual risk; drift {plan.descent_drift_mps:g} m/s assumed)" if plan.descent_risk else
                     "safety descending: every column proven clear")
    return lines


def cmd_inspect(args: argparse.Namespace) -> int:
    """`nightshow inspect FILE`."""
    import numpy as np

    from .showfile import read_show, shared_breaks
    from .skybrush._commands import inspect_skyb, is_skyb
    from .validation import measure_dynamics

    if is_skyb(args.show):
        return inspect_skyb(args)
    show = read_show(args.show)
    print(f"show        {show.name}")
    print(f"file        {args.show} (format {show.format_version}, source sha256 {show.source_sha256[:16]})")
    print(f"origin      {show.origin.lat_deg:.7f} N, {show.origin.lon_deg:.7f} E, {show.origin.amsl_m:g} m AMSL, "
          f"heading {show.heading_deg:g} deg")
    for line in summary_lines(show):
        print(f"            {line}")
    if show.music is not None:
        print(f"music       {show.music.file_name} ({show.music.media_type}, {len(show.music.data)} bytes), "
              f"starting at show time {show.music.offset_s:g} s")
    if show.cues:
        print(f"cues        {', '.join(f'{c.name} {c.t_s:g} s' for c in show.cues)}")
    print(f"networks    {'; '.join(f'{k}: drones {r}' for k, r in enumerate(show.networks.spec(), 1))} "
          "(drone -> network, system id = its rank there)")
    print()
    print(f"{'formation':<20} {'at s':>8} {'hold s':>8} {'parked':>7}")
    for f in show.formations:
        print(f"{f.name[:20]:<20} {f.at_s:8.1f} {f.hold_s:8.1f} {f.n_parked:7d}")
    print()
    print("closest encounters")
    print(f"{'drones':>9} {'t s':>9} {'dist m':>8}  phase")
    for e in show.validation.closest:
        print(f"{e.drone_a:>4}-{e.drone_b:<4} {e.t_s:9.2f} {e.distance_m:8.2f}  {e.phase}")
    print()
    breaks = shared_breaks(show.trajectories)
    dyn = measure_dynamics(breaks, np.stack([t.coeffs for t in show.trajectories], axis=2),
                           airborne=(show.segments.takeoff_end_s, show.segments.landing_start_s)) \
        if breaks is not None else None
    flight = [_airborne_time(t, show.home[i]) for i, t in enumerate(show.trajectories)]
    order = list(range(show.n_drones))
    if dyn is not None:
        order.sort(key=lambda i: -dyn.per_drone_speed_xy[i])
    shown = order if args.all else order[:10]
    print(f"{'drone':>5} {'flight s':>9} {'endurance':>9} {'peak xy m/s':>11} {'peak acc m/s2':>13}")
    for i in shown:
        sp = f"{dyn.per_drone_speed_xy[i]:11.2f}" if dyn is not None else f"{'-':>11}"
        ac = f"{dyn.per_drone_accel[i]:13.2f}" if dyn is not None else f"{'-':>13}"
        print(f"{i + 1:>5} {flight[i]:9.1f} {100 * flight[i] / show.limits.endurance_s:8.0f}% {sp} {ac}")
    if len(shown) < show.n_drones:
        print(f"  ... {show.n_drones - len(shown)} more drones (--all lists them)")
    print()
    print("validation: PASSED" if show.validation.passed else "validation: FAILED")
    for f in show.validation.failures:
        print(f"  {f}")
    return 0


def _airborne_time(tr, pad) -> float:
    """Time between leaving and regaining the pad (z above 1 cm), s."""
    import numpy as np

    t = np.linspace(tr.breaks[0], tr.breaks[-1], 2001)
    z = tr.evaluate(t)[:, 2] - pad[2]
    up = np.nonzero(z > 0.01)[0]
    if not len(up):
        return 0.0
    return float(t[min(up[-1] + 1, len(t) - 1)] - t[max(up[0] - 1, 0)])


CSV_HEADER = "t,x,y,z,vx,vy,vz,ax,ay,az,r,g,b"


def cmd_export_csv(args: argparse.Namespace) -> int:
    """`nightshow export-csv FILE DIR`: all files appear together or none do."""
    import numpy as np

    from .cli import output_directory
    from .showfile import read_show
    from .skybrush._commands import export_csv_skyb, is_skyb

    output_directory(args.directory)
    if is_skyb(args.show):
        return export_csv_skyb(args)
    show = read_show(args.show)
    out = Path(args.directory)
    out.mkdir(parents=True, exist_ok=True)
    n_samples = int(np.ceil(show.segments.end_s * show.rate_hz - 1e-9)) + 1
    t = np.arange(n_samples) / show.rate_hz
    width = max(2, len(str(show.n_drones)))
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=out))
    try:
        for i, (tr, lt) in enumerate(zip(show.trajectories, show.lights)):
            cols = np.column_stack([t, tr.evaluate(t), tr.evaluate(t, 1), tr.evaluate(t, 2)])
            rgb = np.clip(np.rint(lt.evaluate(t)), 0, 255).astype(int)
            body = np.column_stack([cols, rgb])
            fmt = ["%.4f"] + ["%.6f"] * 9 + ["%d"] * 3
            np.savetxt(tmp / f"drone_{i + 1:0{width}d}.csv", body, fmt=fmt, delimiter=",",
                       header=CSV_HEADER, comments="")
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {show.n_drones} files drone_{1:0{width}d}.csv .. drone_{show.n_drones:0{width}d}.csv to {out} "
          f"({n_samples} samples each at {show.rate_hz:g} Hz)")
    return 0

