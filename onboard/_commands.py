"""The `nightshow emulate` subcommand. Only argparse at module level."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from link.errors import LinkError

from .errors import OnboardError

USER_ERRORS = (OnboardError, LinkError)
"""Errors the CLI prints as one line with exit status 2."""


def wind_arg(text: str) -> float | tuple[float, float, float]:
    """`--wind`: a speed (m/s, >= 0) or an `X,Y,Z` vector (m/s, show frame)."""
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) == 1 and parts[0] >= 0 and math.isfinite(parts[0]):
        return parts[0]
    if len(parts) == 3 and all(math.isfinite(v) for v in parts):
        return (parts[0], parts[1], parts[2])
    raise argparse.ArgumentTypeError(f"{text!r}: give a speed in m/s (e.g. 4) or a vector X,Y,Z (e.g. 3,-2,0)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add `emulate`."""
    p = sub.add_parser("emulate", help="emulate the fleet's autopilots flying a compiled show")
    p.add_argument("show", help="compiled .nshow file")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--batch", action="store_true", help="simulated clock, as fast as it computes")
    mode.add_argument("--live", action="store_true", help="one drone on the real (or --speed) clock, over the link")
    p.add_argument("--drones", help="drone numbers, e.g. 1-16 or 1,3,5 (default: all)")
    p.add_argument("--wind", type=wind_arg, default=0.0, metavar="SPEED|X,Y,Z",
                   help="constant wind (plus gusts), m/s: a speed (direction from the seed) or a show-frame vector")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fault", action="append", default=[], metavar="DRONE:NAME@T",
                   help="inject a fault at show time T s, e.g. 3:gps_loss@120 (repeatable)")
    p.add_argument("--report", help="JSON report to write (batch)")
    p.add_argument("--avoid", choices=("none", "nmpc"), default="none",
                   help="online avoidance: nmpc, drones give way to a drone off its plan (prioritised NMPC)")
    p.add_argument("--gcs", help="live: ground station HOST:PORT[,HOST:PORT] (one per link)")
    p.add_argument("--drone", type=int, help="live: this drone's number")
    p.add_argument("--keys", help="live: this drone's key file")
    p.add_argument("--speed", type=float, default=1.0, help="live: simulated seconds per wall second")
    p.add_argument("--state-dir", help="live: where the flight log goes (a private directory, created 0700)")
    p.add_argument("--bind", metavar="HOST", help="live: local address of the drone's sockets (default: all "
                   "interfaces, so a ground station on another machine is reachable)")
    p.add_argument("--anchor", help="live: WALL:UTC seconds shared by a rehearsal's processes (with --speed)")
    p.add_argument("--clock-offset-ms", type=float, default=0.0, help="live: this drone's clock error")
    p.add_argument("--report-file", help="live: JSON report written on exit")
    p.add_argument("--parent-pid", type=int, metavar="PID",
                   help="live: stop when process PID ends, even killed (a rehearsal passes its own pid)")
    p.set_defaults(handler=cmd_emulate)

    p = sub.add_parser("montecarlo", help="batch runs under random wind and thrust efficiency, worst case named")
    p.add_argument("show", help="compiled .nshow file")
    p.add_argument("--cases", type=int, default=50)
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-wind", type=float, default=4.0, help="largest horizontal wind, m/s")
    p.add_argument("--drones", help="drone numbers (default all)")
    p.add_argument("--scheduler", help="Dask scheduler, e.g. tcp://HOST:8786 (needs nightshow[cluster])")
    p.add_argument("--report", help="JSON file for the results")
    p.set_defaults(handler=cmd_montecarlo)

    p = sub.add_parser("study", help="reproduce a paper's study (nmpc: the NMPC collision-avoidance paper)")
    studies = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    p = studies.add_parser("nmpc", help="the three NMPC avoidance strategies: waypoints, intersecting paths, Monte Carlo")
    p.add_argument("--cases", type=int, default=50, help="Monte Carlo cases (default 50)")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--scheduler", help="Dask scheduler, e.g. tcp://HOST:8786 (needs nightshow[cluster])")
    p.add_argument("--seed", type=int, default=0, help="draws the Monte Carlo cases (default 0)")
    p.add_argument("--max-wind", type=float, default=4.0, help="largest horizontal wind of a case, m/s")
    p.add_argument("--horizon", type=int, default=20, help="prediction steps of 0.1 s (default 20)")
    p.add_argument("--mean-speed", type=float, default=0.5, help="mean speed of the scenarios' legs, m/s")
    p.add_argument("--strategies", default="constraint,cost,corridor",
                   help="comma-separated, from constraint, cost, corridor")
    p.add_argument("--nominal-model", action="store_true",
                   help="predict with the nominal model only (no disturbance estimate)")
    p.add_argument("--report", required=True, metavar="DIR", help="directory for report.html and study.json")
    p.set_defaults(handler=cmd_study_nmpc)


def parse_drones(text: str | None, n: int) -> list[int]:
    """Drone numbers from `1-16`, `1,3,5` or None (all of 1..n).

    Args:
        text: the argument.
        n: drones in the show.

    Returns:
        Sorted drone numbers.
    """
    if not text:
        return list(range(1, n + 1))
    out: set[int] = set()
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                out.update(range(a, b + 1))
            else:
                out.add(int(part))
    except ValueError:
        raise OnboardError(f"--drones {text!r}: expected numbers or ranges like 1-16,20") from None
    bad = sorted(d for d in out if not 1 <= d <= n)
    if bad:
        raise OnboardError(f"--drones: drone {bad[0]} is not in the show (it has drones 1..{n})")
    return sorted(out)


def cmd_emulate(args: argparse.Namespace) -> int:
    """`nightshow emulate SHOW --batch ... --report out.json` or `--live --gcs HOST:PORT`."""
    from choreography.showfile import read_show

    from choreography.cli import output_file

    from .faults import parse_fault
    from .vehicle import FleetConfig

    if args.report:
        output_file(args.report, "report.json")
    show = read_show(args.show)
    faults = tuple(parse_fault(f) for f in args.fault)
    for f in faults:
        if not 1 <= f.drone <= show.n_drones:
            raise OnboardError(f"--fault {f.drone}:{f.name}@{f.t_s:g}: drone {f.drone} is not in the show")
    vector = isinstance(args.wind, tuple)
    cfg = FleetConfig(wind_mps=math.hypot(*args.wind) if vector else args.wind,
                      wind_vector=args.wind if vector else None, seed=args.seed, faults=faults, avoid=args.avoid)
    if args.live:
        return _live(args, show, cfg)
    from .batch import run_batch
    from .flown import separation_line

    drones = parse_drones(args.drones, show.n_drones)
    report = run_batch(show, drones, cfg)
    if args.report:
        from choreography.showfile import write_atomic

        write_atomic(Path(args.report), (json.dumps(report, indent=1) + "\n").encode())
    d = report["drones"]
    print(f"emulated {len(drones)} drones of {show.name!r} in {cfg.wind_mps:g} m/s wind "
          f"({report['timing']['simulated_s']:.0f} s simulated in {report['timing']['wall_s']:.1f} s, "
          f"{report['timing']['realtime_factor']}x real time)")
    print(f"{'drone':>5} {'rms m':>7} {'max m':>7} {'max v err':>9}  final state")
    for k, v in d.items():
        fmt = (lambda x, w: f"{x:{w}.3f}" if x is not None else f"{'-':>{w}}")
        causes = [e["cause"] for e in v["events"] if e["mode"] in ("return_home", "safety_landing",
                                                                    "safety_descending", "terminated")
                  and not e["cause"].startswith("show")]
        print(f"{k:>5} {fmt(v['rms_error_m'], 7)} {fmt(v['max_error_m'], 7)} {fmt(v['max_velocity_error_mps'], 9)}"
              f"  {v['final_state']}{' (' + causes[-1] + ')' if causes else ''}"
              f"{'' if v['landed_on_pad'] or v['final_state'] != 'landed' else ' OFF PAD'}")
    if report["min_separation_flown_m"] is not None:
        print(separation_line(report["min_separation_flown_m"], report["min_separation_pair"],
                              report["min_separation_t"], report["min_separation_planned_m"], show.min_separation_m))
    av = report.get("avoidance")
    if av is not None:
        gave = ", ".join(f"{k} ({v:.1f} s)" for k, v in av["engaged_s"].items()) or "none"
        cpu = f", {av['cpu_per_solve_ms']:.1f} ms CPU each" if av["solves"] else ""
        print(f"avoidance (nmpc, {av['constraint_distance_m']:.2f} m): drones that gave way: {gave}; "
              f"{av['solves']} solves{cpu}, {av['solver_failures']} failed")
    if args.report:
        print(f"report: {args.report}")
    for line in report["failures"]:
        print(f"UNSAFE: {line}")
    return 1 if report["failures"] else 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """`nightshow montecarlo SHOW --cases N [--workers W] [--seed S] [--scheduler tcp://HOST:PORT]`."""
    from choreography.showfile import read_show, write_atomic

    from choreography.cli import output_file

    from .montecarlo import make_cases, run_montecarlo, worst

    if args.report:
        output_file(args.report, "montecarlo.json")
    show = read_show(args.show)                     # fail early on a bad file
    if args.cases < 1:
        raise OnboardError(f"--cases must be at least 1, got {args.cases}")
    drones = parse_drones(args.drones, show.n_drones)
    cases = make_cases(args.cases, args.seed, args.max_wind)
    results = run_montecarlo(str(Path(args.show).resolve()), cases, workers=args.workers,
                             scheduler=args.scheduler, drones=drones)
    print(f"{'case':>4} {'wind x, y, z m/s':>22} {'alpha':>6} {'min dist m':>10} {'rmse m':>7} {'max m':>6} "
          f"{'cpu/step us':>11}  failsafes")
    for r in results:
        w = ", ".join(f"{v:5.2f}" for v in r["wind"])
        md = f"{r['min_distance_m']:10.2f}" if r["min_distance_m"] is not None else f"{'-':>10}"
        print(f"{r['case']:>4} {w:>22} {r['alpha']:6.3f} {md} {r['rmse_m'] or 0:7.3f} {r['max_error_m'] or 0:6.2f} "
              f"{r['cpu_per_step_us']:11.0f}  {', '.join(r['failsafes']) or '-'}")
    bad = worst(results)
    print(f"worst case: {bad['case']} (wind {bad['wind']} m/s, alpha {bad['alpha']}): min distance "
          f"{bad['min_distance_m']:.2f} m, rmse {bad['rmse_m']:.3f} m"
          + (f", failsafes {', '.join(bad['failsafes'])}" if bad["failsafes"] else ""))
    if args.report:
        write_atomic(Path(args.report), (json.dumps({"cases": results, "worst": bad["case"]}, indent=1) + "\n").encode())
    return 0


def cmd_study_nmpc(args: argparse.Namespace) -> int:
    """`nightshow study nmpc [--cases N] [--workers W] [--scheduler tcp://HOST:PORT] --report DIR`."""
    import sys
    import time
    from dataclasses import replace

    from .nmpc import AVOIDING, NmpcParams
    from .nmpc.report import write_report
    from .nmpc.study import StudyConfig, run_study

    if args.cases < 0:
        raise OnboardError(f"--cases must be 0 or more, got {args.cases}")
    if args.workers < 1:
        raise OnboardError(f"--workers must be at least 1, got {args.workers}")
    if args.horizon < 2:
        raise OnboardError(f"--horizon must be at least 2 steps, got {args.horizon}")
    if not (args.mean_speed > 0 and math.isfinite(args.mean_speed)):
        raise OnboardError(f"--mean-speed must be a speed > 0 in m/s, got {args.mean_speed}")
    if not (args.max_wind >= 0 and math.isfinite(args.max_wind)):
        raise OnboardError(f"--max-wind must be a speed >= 0 in m/s, got {args.max_wind}")
    strategies = tuple(s.strip() for s in args.strategies.split(",") if s.strip())
    bad = [s for s in strategies if s not in AVOIDING]
    if bad or not strategies:
        raise OnboardError(f"--strategies {args.strategies!r}: expected some of {', '.join(AVOIDING)}")
    from choreography.cli import output_directory

    out = output_directory(args.report)
    params = replace(NmpcParams(), horizon=args.horizon, **({"disturbance_gain": 0.0} if args.nominal_model else {}))
    cfg = StudyConfig(params=params, cases=args.cases, seed=args.seed, max_wind_mps=args.max_wind,
                      mean_speed_mps=args.mean_speed, strategies=strategies)
    tty = sys.stderr.isatty()
    t0 = time.perf_counter()

    def progress(done: int, total: int) -> None:
        if tty:
            sys.stderr.write(f"\rrun {done} of {total} ({time.perf_counter() - t0:.0f} s)")
            sys.stderr.flush()

    summary = run_study(cfg, workers=args.workers, scheduler=args.scheduler, progress=progress)
    if tty:
        sys.stderr.write("\r" + " " * 40 + "\r")
    page, data = write_report(summary, out)
    runs = len(summary["runs"])
    print(f"study nmpc: {args.cases} Monte Carlo cases (seed {args.seed}) + waypoints + intersecting, "
          f"{len(strategies)} strategies: {runs} runs in {summary['wall_s']:.0f} s "
          f"({'Dask ' + args.scheduler if args.scheduler else f'{args.workers} worker(s)'})")
    print(f"{'strategy':<11}{'min dist m':>11}{'inside d_s':>11}{'rmse m':>9}{'max dev m':>10}{'cpu ms':>8}"
          f"{'max ms':>8}{'crossing m':>11}  worst case")
    for s, t in summary["strategies"].items():
        w = t["worst_case"]
        fmt = (lambda v, spec: format(v, spec) if v is not None else "-")
        print(f"{s:<11}{fmt(t['min_distance_m'], '11.3f')}{t['violations']:>6} of {t['cases']:<3}"
              f"{fmt(t['rmse_m'], '9.4f')}{fmt(t['max_axis_deviation_m'], '10.3f')}{t['cpu_mean_ms']:8.2f}"
              f"{t['cpu_max_ms']:8.1f}{fmt(t['intersecting_min_distance_m'], '11.3f')}"
              f"  {'case ' + str(w['case']) + ' (' + format(w['min_distance_m'], '.3f') + ' m)' if w else '-'}")
    for c in summary["conclusions"]:
        print(f"{'reproduced    ' if c['reproduced'] else 'NOT reproduced'}  {c['claim']}: {c['evidence']}")
    print(f"report: {page}, {data}")
    return 0


def _live(args: argparse.Namespace, show, cfg) -> int:
    import asyncio

    from .live import run_live

    if not (args.gcs and args.drone and args.keys):
        raise OnboardError("--live needs --gcs HOST:PORT, --drone N and --keys FILE")
    if not 1 <= args.drone <= show.n_drones:
        raise OnboardError(f"--drone {args.drone}: not in the show (it has drones 1..{show.n_drones})")
    if args.report_file:
        from choreography.cli import output_file

        output_file(args.report_file, "live-report.json")
    addrs = []
    for part in args.gcs.split(","):
        host, _, port = part.rpartition(":")
        if not host or not port.isdigit():
            raise OnboardError(f"--gcs {part!r}: expected HOST:PORT")
        addrs.append((host, int(port)))
    anchor = None
    if args.anchor:
        try:
            wall, utc = (float(x) for x in args.anchor.split(":"))
        except ValueError:
            raise OnboardError(f"--anchor {args.anchor!r}: expected WALL:UTC seconds") from None
        anchor = (wall, utc)
    asyncio.run(run_live(show, args.drone, args.keys, addrs, cfg, speed=args.speed, state_dir=args.state_dir,
                         anchor=anchor, clock_offset_ms=args.clock_offset_ms, report_file=args.report_file,
                         bind_host=args.bind, parent_pid=args.parent_pid))
    return 0

