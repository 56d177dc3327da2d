"""The `nightshow gcs`, `command`, `rehearse` and `preview` subcommands. Only argparse at module level."""

from __future__ import annotations

import argparse
import sys

from link.errors import LinkError

from .errors import GcsError

ACTION_NAMES = ("abort", "arm", "land", "origin_sync", "preflight_check", "return_home", "takeoff", "terminate")
"""`gcs.command.ACTIONS`' names, sorted; spelled out here so that `nightshow --help` need not load the dialect."""

USER_ERRORS = (LinkError, GcsError)
"""Errors the CLI prints as one line with exit status 2."""

_PREVIEW_NOTE = "note: the preview has no login: anyone who can reach {host}:{port} can watch it (it has no commands)"


def register(sub: argparse._SubParsersAction) -> None:
    """Add `gcs` and `preview`."""
    p = sub.add_parser("gcs", help="the ground station dashboard for a live fleet")
    p.add_argument("--show", required=True, help="compiled .nshow the fleet flies")
    p.add_argument("--keys", required=True, help="key directory with master.key")
    p.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    p.add_argument("--host", default="127.0.0.1",
                   help="dashboard address (default loopback; another needs the token, which is always on unless "
                        "--no-token)")
    p.add_argument("--no-token", action="store_true",
                   help="serve the dashboard without its per-run token (loopback only; the Origin check stays)")
    p.add_argument("--link", action="append", default=[], metavar="HOST:PORT",
                   help="a radio link to listen on (repeat for the second link; default 127.0.0.1:14550)")
    p.add_argument("--log", default="gcs-events.log", help="event log file")
    p.set_defaults(handler=cmd_gcs)

    p = sub.add_parser("command", help="send one fleet command from the terminal, without the dashboard",
                       description="Listen on the ground station's links (instead of `nightshow gcs`), let each "
                                   "addressed drone start a session, send the command until it answers. Exit 0 "
                                   "when every drone accepted, 1 otherwise, 2 on bad input.")
    p.add_argument("action", choices=ACTION_NAMES, metavar="ACTION",
                   help="one of " + ", ".join(ACTION_NAMES))
    p.add_argument("--keys", required=True, help="key directory with master.key")
    p.add_argument("--link", action="append", required=True, metavar="HOST:PORT",
                   help="a radio link to listen on, as for gcs (repeat for the second link)")
    p.add_argument("--drone", required=True, help="N, a list such as 1-4,7, or all")
    p.add_argument("--confirm", action="store_true", help="required for terminate (it cuts the motors)")
    p.add_argument("--show", help="compiled .nshow: needed by takeoff and origin_sync; sets what all means")
    p.add_argument("--in", dest="takeoff_in", type=float, default=30.0, metavar="SECONDS",
                   help="takeoff: t1 this many seconds from now (default 30)")
    p.add_argument("--hold", type=float, default=10.0, metavar="SECONDS",
                   help="takeoff: hover between the climb and the path (default 10)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="SECONDS",
                   help="give up on a drone that has not answered after this long (default 10)")
    p.set_defaults(handler=cmd_command)
    p = sub.add_parser("rehearse", help="fly the whole fleet on this machine: one process per drone, the real link")
    p.add_argument("source", help="show source (.toml, compiled first) or compiled .nshow")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--start-in", default="30s",
                      help="take-off this long (simulated) after every drone is up and checked (default 30s)")
    when.add_argument("--start-at", help="UTC time of take-off, HH:MM or HH:MM:SS (the next within 12 h)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    p.add_argument("--headless", action="store_true", help="no dashboard")
    p.add_argument("--port", type=int, default=8080, help="dashboard port")
    p.add_argument("--fault", action="append", default=[], metavar="DRONE:NAME@T", help="as for emulate")
    p.add_argument("--link-fault", action="append", default=[], metavar="KIND[:K=V,...][@T0[-T1]]",
                   help="radio_down:radio=N, loss:percent=P, burst:percent=P,mean_ms=M or forge:rate_hz=R, "
                        "over show time T0 to T1 (default all)")
    p.add_argument("--faults", metavar="FILE", help="faults file: [[drone]] and [[link]] tables")
    p.add_argument("--wind", type=float, default=0.0, metavar="SPEED",
                   help="constant wind over the whole fleet, m/s (direction from the seed; plus gusts)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--avoid", choices=("none", "nmpc"), default="none",
                   help="online avoidance in every drone: nmpc, drones give way to a drone off its plan")
    p.add_argument("--report", help="JSON report to write")
    p.add_argument("--max-lag-ms", type=float, default=1000.0, metavar="MS",
                   help="largest lag (simulated ms) of a drone behind the shared clock for the run to count "
                        "(default 1000)")
    p.set_defaults(handler=cmd_rehearse)

    p = sub.add_parser("preview", help="play a compiled show in the browser, no fleet")
    p.add_argument("show")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1")
    p.set_defaults(handler=cmd_preview)


def _links(texts: list[str]) -> list[tuple[str, int]]:
    links = []
    for text in texts:
        host, _, port = text.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise GcsError(f"--link {text!r}: expected HOST:PORT")
        links.append((host.strip("[]"), int(port)))
    return links


def cmd_gcs(args: argparse.Namespace) -> int:
    """`nightshow gcs --show FILE --keys DIR`."""
    import asyncio

    from choreography.showfile import read_show
    from link.clock import SystemClock
    from link.keys import load_master, lock_key, master_path

    from .access import DashboardAccess, new_token
    from .app import GroundStation

    access = DashboardAccess(args.host, None if args.no_token else new_token())
    show = read_show(args.show)
    master = load_master(args.keys)
    lock = lock_key(master_path(args.keys))
    links = _links(args.link or ["127.0.0.1:14550"])
    gs = GroundStation(show, master, SystemClock(), links, args.host, args.port, args.log, access=access)

    async def main():
        await gs.start()
        print(f"dashboard on {gs.url}\nlinks on " + ", ".join(f"{h}:{p}" for h, p in gs.link_addrs), flush=True)
        for k, addrs in enumerate(gs.network_addrs[1:], 2):        # a fleet over 254 drones: its other networks
            print(f"network {k} links on " + ", ".join(f"{h}:{p}" for h, p in addrs), flush=True)
        await gs.run(asyncio.Event())

    try:
        asyncio.run(main())
    finally:
        lock.release()
    return 0


def cmd_command(args: argparse.Namespace) -> int:
    """`nightshow command --keys DIR --link HOST:PORT [--link HOST:PORT] --drone N|all ACTION`."""
    import asyncio

    from link.clock import SystemClock
    from link.keys import load_master, lock_key, master_path

    from .command import MIN_TAKEOFF_IN_S, NEEDS_CONFIRM, NEEDS_SHOW, parse_drones, send_command, summary

    if args.action in NEEDS_CONFIRM and not args.confirm:
        raise GcsError(f"{args.action} cuts the motors of every drone addressed: add --confirm to send it")
    show = None
    if args.show:
        from choreography.showfile import read_show

        show = read_show(args.show)
    elif args.action in NEEDS_SHOW:
        raise GcsError(f"{args.action} takes its content from the show: add --show FILE.nshow")
    if args.action == "takeoff" and not args.takeoff_in >= MIN_TAKEOFF_IN_S:
        raise GcsError(f"--in {args.takeoff_in:g}: take-off must be at least {MIN_TAKEOFF_IN_S:g} s away")
    if not args.timeout > 0:
        raise GcsError(f"--timeout must be > 0 s, got {args.timeout:g}")
    if not args.hold >= 0:
        raise GcsError(f"--hold must be >= 0 s, got {args.hold:g}")
    links = _links(args.link)
    drones = parse_drones(args.drone, args.keys, show.n_drones if show is not None else None)
    if show is not None and drones[-1] > show.n_drones:
        raise GcsError(f"--drone: drone {drones[-1]} is not in the show (it has drones 1..{show.n_drones})")
    master = load_master(args.keys)
    with lock_key(master_path(args.keys)):
        answers = asyncio.run(send_command(master, SystemClock(), links, drones, args.action, show=show,
                                           takeoff_in_s=args.takeoff_in, hold_s=args.hold,
                                           timeout_s=args.timeout,
                                           networks=show.networks if show is not None else None))
    lines, ok = summary(args.action, answers)
    print("\n".join(lines), flush=True)
    return 0 if ok else 1


def _start_in(args) -> float:
    text = args.start_in.strip().lower().removesuffix("s")
    try:
        value = float(text)
    except ValueError:
        raise LinkError(f"--start-in {args.start_in!r}: expected seconds such as 30s") from None
    if value < 1:
        raise LinkError("--start-in must be at least 1 s")
    return value


def start_delay(start_at: str, now_utc_s: float, earliest_s: float = 5.0) -> float:
    """Seconds from now to the next `HH:MM[:SS]` UTC within 12 hours.

    Args:
        start_at: the `--start-at` text.
        now_utc_s: UTC now, s.
        earliest_s: shortest delay accepted, s.

    Raises:
        LinkError: malformed, out of range, in the past (by up to 12 h) or sooner than `earliest_s`.
    """
    parts = start_at.strip().split(":")
    try:
        if len(parts) not in (2, 3) or not all(p.isdigit() for p in parts):
            raise ValueError
        h, m, sec = int(parts[0]), int(parts[1]), int(parts[2]) if len(parts) == 3 else 0
        if not (h < 24 and m < 60 and sec < 60):
            raise ValueError
    except ValueError:
        raise LinkError(f"--start-at {start_at!r}: expected HH:MM or HH:MM:SS (UTC, 24-hour)") from None
    now = now_utc_s % 86400
    ahead = (h * 3600 + m * 60 + sec - now) % 86400
    clock = f"{int(now // 3600):02d}:{int(now % 3600 // 60):02d}:{int(now % 60):02d}"
    if ahead > 43200:
        raise LinkError(f"--start-at {start_at}: that is {(86400 - ahead) / 60:.0f} min in the past (UTC now {clock})")
    if ahead < earliest_s:
        raise LinkError(f"--start-at {start_at}: less than {earliest_s:g} s from now (UTC now {clock}); "
                        "the fleet needs time to start and pass its pre-flight checks")
    return ahead


def cmd_rehearse(args: argparse.Namespace) -> int:
    """`nightshow rehearse SOURCE [--start-in 30s | --start-at 19:20] [--speed K] [--headless] --report FILE`."""
    import time

    from link.air import parse_link_fault
    from onboard.flown import separation_line

    from .rehearse import RehearsalConfig, check_fault, load_faults, rehearse

    if args.speed <= 0:
        raise LinkError(f"--speed must be > 0, got {args.speed}")
    if not 0 <= args.wind < 30:
        raise LinkError(f"--wind must be a speed from 0 to 30 m/s, got {args.wind}")
    drone_faults = tuple(check_fault(f, f"--fault {f!r}") for f in args.fault)
    link_faults = tuple(parse_link_fault(f) for f in args.link_fault)
    if args.faults:
        more, more_links = load_faults(args.faults)
        drone_faults, link_faults = drone_faults + more, link_faults + more_links
    now = time.time()
    start_utc = now + start_delay(args.start_at, now) if args.start_at else None
    cfg = RehearsalConfig(speed=args.speed, start_in_s=_start_in(args), start_utc=start_utc,
                          headless=args.headless, http_port=args.port,
                          faults=drone_faults, link_faults=link_faults, seed=args.seed, wind_mps=args.wind,
                          max_lag_ms=args.max_lag_ms, avoid=args.avoid)
    if args.report:
        from choreography.cli import output_file

        output_file(args.report, "rehearsal.json")
    status, report = rehearse(args.source, cfg, args.report)
    print(f"{'drone':>5} {'rms m':>7} {'max m':>7}  {'final state':<18} pad")
    for k, v in report["drones"].items():
        rms = f"{v['rms_error_m']:7.3f}" if v.get("rms_error_m") is not None else f"{'-':>7}"
        mx = f"{v['max_error_m']:7.3f}" if v.get("max_error_m") is not None else f"{'-':>7}"
        print(f"{k:>5} {rms} {mx}  {v['final_state']:<18} {'yes' if v['landed_on_pad'] else 'NO'}")
    spread = report["start_spread_ms"]
    print(f"path-start spread {spread:.2f} ms; emulation lag behind the clock at most "
          f"{report['max_lag_ms']:.0f} ms (simulated)" if spread is not None else "no path start recorded")
    if report["min_separation_flown_m"] is not None:
        print(separation_line(report["min_separation_flown_m"], report["min_separation_pair"],
                              report.get("min_separation_t"), report["min_separation_planned_m"],
                              report["min_separation_required_m"]))
    if report.get("clock_offset_error_ms") is not None:
        rtt = max(v["clock_sync_rtt_ms"] for v in report["drones"].values() if v.get("clock_sync_rtt_ms") is not None)
        print(f"clock sync: each drone's offset measured within {report['clock_offset_error_ms']:.2f} ms of its "
              f"error (round trips up to {rtt:.2f} ms, simulated)")
    if report.get("drone_cores"):
        print(f"drone processes: {report['step_cpu_ms']:.3f} ms of CPU per control step, "
              f"{report['drone_cores']:.2f} cores at {args.speed:g}x")
    for i, link in enumerate(report["link"]):
        down = link["downlink"]
        print(f"radio {i + 1}: to ground sent {link['sent']}, received {link['received']}, lost {link['lost']}, "
              f"duplicates {link['duplicates']}, rejected {sum(link['rejected'].values())}; to drones sent "
              f"{down['sent']}, received {down['received']}, lost {down['lost']}, "
              f"rejected {sum(down['rejected'].values())}")
    for i, air in enumerate(report.get("air", [])):
        forged = sum(air["forged"].values())
        print(f"air, radio {i + 1}: dropped {air['dropped_up']} up and {air['dropped_down']} down"
              + (f", forged {forged}" if forged else ""))
    if args.report:
        print(f"report: {args.report}")
    from .rehearse import WARN_LAG_MS

    if not report["kept_up"]:
        print(f"rehearsal: the emulation fell {report['max_lag_ms'] / 1000:.1f} s (simulated) behind the shared "
              f"clock: this machine cannot run {len(report['drones'])} drones at {args.speed:g}x; the fleet was not "
              "synchronous. Use a lower --speed.")
    elif (report["max_lag_ms"] or 0) > WARN_LAG_MS:
        at = f" at show time {report['max_lag_at_s']:.1f} s" if report.get("max_lag_at_s") is not None else ""
        print(f"rehearsal: warning: the emulation stalled up to {report['max_lag_ms']:.0f} ms (simulated) behind the "
              f"shared clock{at} (a busy machine)")
    print("rehearsal: " + ("every drone landed on its pad" if status == 0 else
                           "FAILED: " + ("; ".join(report["failures"]) or "interrupted")))
    return status


def _note_open_preview(host: str, port: int) -> None:
    from .access import is_loopback

    if not is_loopback(host):
        print(_PREVIEW_NOTE.format(host=host, port=port), file=sys.stderr)


def cmd_preview(args: argparse.Namespace) -> int:
    """`nightshow preview FILE`."""
    import asyncio

    from choreography.showfile import read_show

    from .preview import Preview

    show = read_show(args.show)
    _note_open_preview(args.host, args.port)
    pv = Preview(show, args.host, args.port)
    print(f"preview on http://{args.host}:{args.port}", flush=True)
    asyncio.run(pv.run(asyncio.Event()))
    return 0
