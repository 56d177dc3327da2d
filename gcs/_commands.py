"""The `nightshow gcs` and `nightshow preview` subcommands. Only argparse at module level."""

from __future__ import annotations

import argparse
import sys

from link.errors import LinkError

USER_ERRORS = (LinkError,)
"""Errors the CLI prints as one line with exit status 2."""

_WARNING = ("warning: the dashboard has no login: anyone who can reach {host}:{port} can command the fleet")


def register(sub: argparse._SubParsersAction) -> None:
    """Add `gcs` and `preview`."""
    p = sub.add_parser("gcs", help="the ground station dashboard for a live fleet")
    p.add_argument("--show", required=True, help="compiled .nshow the fleet flies")
    p.add_argument("--keys", required=True, help="key directory with master.key")
    p.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="dashboard address (default loopback; see the warning)")
    p.add_argument("--link", action="append", default=[], metavar="HOST:PORT",
                   help="a radio link to listen on (repeat for the second link; default 127.0.0.1:14550)")
    p.add_argument("--log", default="gcs-events.log", help="event log file")
    p.set_defaults(handler=cmd_gcs)
    p = sub.add_parser("preview", help="play a compiled show in the browser, no fleet")
    p.add_argument("show")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1")
    p.set_defaults(handler=cmd_preview)


def _check_host(host: str, port: int) -> None:
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(_WARNING.format(host=host, port=port), file=sys.stderr)


def cmd_gcs(args: argparse.Namespace) -> int:
    """`nightshow gcs --show FILE --keys DIR`."""
    import asyncio

    from choreography.showfile import read_show
    from link.clock import SystemClock
    from link.keys import load_master

    from .app import GroundStation

    show = read_show(args.show)
    master = load_master(args.keys)
    links = []
    for text in args.link or ["127.0.0.1:14550"]:
        host, _, port = text.rpartition(":")
        if not host or not port.isdigit():
            raise LinkError(f"--link {text!r}: expected HOST:PORT")
        links.append((host, int(port)))
    _check_host(args.host, args.port)
    gs = GroundStation(show, master, SystemClock(), links, args.host, args.port, args.log)

    async def main():
        await gs.start()
        print(f"dashboard on http://{args.host}:{args.port}; links on "
              + ", ".join(f"{h}:{p}" for h, p in gs.link_addrs), flush=True)
        await gs.run(asyncio.Event())

    asyncio.run(main())
    return 0


def cmd_preview(args: argparse.Namespace) -> int:
    """`nightshow preview FILE`."""
    import asyncio

    from choreography.showfile import read_show

    from .preview import Preview

    show = read_show(args.show)
    _check_host(args.host, args.port)
    pv = Preview(show, args.host, args.port)
    print(f"preview on http://{args.host}:{args.port}", flush=True)
    asyncio.run(pv.run(asyncio.Event()))
    return 0
