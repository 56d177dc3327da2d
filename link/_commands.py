"""The `nightshow keys` subcommands. Only argparse at module level."""

from __future__ import annotations

import argparse

from .errors import KeyFileError, LinkError

USER_ERRORS = (LinkError,)
"""Errors the CLI prints as one line with exit status 2."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `keys init` and `keys provision`."""
    p = sub.add_parser("keys", help="fleet link keys")
    ks = p.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    q = ks.add_parser("init", help="create DIR/master.key (mode 0600); refuses to overwrite")
    q.add_argument("directory")
    q.add_argument("--key-id", type=int, default=1, help="key identifier carried in every datagram (1..255)")
    q.set_defaults(handler=cmd_init)
    q = ks.add_parser("provision", help="write a drone's key file from the master key")
    q.add_argument("directory")
    q.add_argument("--drone", required=True, help="system id, or a range such as 1-16")
    q.add_argument("--network", type=int, default=1,
                   help="the drones' network (fleets over 254 drones fly on several; default 1)")
    q.set_defaults(handler=cmd_provision)


def _drones(text: str) -> list[int]:
    try:
        if "-" in text:
            a, b = (int(x) for x in text.split("-", 1))
            return list(range(a, b + 1))
        return [int(text)]
    except ValueError:
        raise KeyFileError(f"--drone: expected a number or a range like 1-16, got {text!r}") from None


def cmd_init(args: argparse.Namespace) -> int:
    """`nightshow keys init DIR`."""
    from .keys import init_master

    if not 1 <= args.key_id <= 255:
        raise KeyFileError(f"--key-id must be 1..255, got {args.key_id}")
    path = init_master(args.directory, args.key_id)
    print(f"wrote {path} (mode 0600, key id {args.key_id}); keep it off the drones")
    return 0


def cmd_provision(args: argparse.Namespace) -> int:
    """`nightshow keys provision DIR --drone N [--network K]`."""
    from .keys import provision_drone

    for n in _drones(args.drone):
        print(f"wrote {provision_drone(args.directory, n, args.network)} (mode 0600)")
    return 0
