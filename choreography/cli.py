"""The `nightshow` command: one parser, subcommands owned by their packages.

Each package that has commands exposes `register(subparsers)` and
`USER_ERRORS` in its `_commands` module; this entry point imports those
modules by name (they import little at module level, so `nightshow --help`
stays fast) and dispatches. Errors a user can fix print one line and exit
with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Callable, Sequence

from .errors import ShowError

_PACKAGES = ("choreography._commands", "choreography.skybrush._commands", "link._commands", "onboard._commands",
             "gcs._commands")
"""Modules that register subcommands, in help order."""

EXIT_USAGE = 2


class UserError(Exception):
    """A problem the user can fix; printed as one line, exit status 2."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `nightshow` command line.

    Args:
        argv: arguments without the program name; None for `sys.argv[1:]`.

    Returns:
        The exit status.
    """
    parser = argparse.ArgumentParser(prog="nightshow", description="Offline drone light show toolkit.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    # Run as `python -m choreography.cli`, this module is `__main__` and the commands raise the UserError
    # of the imported `choreography.cli`: both are user errors.
    user_errors: tuple[type[Exception], ...] = (ShowError, UserError,
                                                importlib.import_module("choreography.cli").UserError)
    for name in _PACKAGES:
        module = importlib.import_module(name)
        module.register(sub)
        user_errors += tuple(getattr(module, "USER_ERRORS", ()))
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except user_errors as exc:
        for line in str(exc).splitlines() or [type(exc).__name__]:  # several problems: one line each
            print(f"nightshow: error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("nightshow: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`nightshow inspect ... | head`): stop quietly, as other tools do.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:
        # A file the command reads or writes is not usable (a commands checks its outputs up front with
        # `output_file` / `output_directory`; this catches what only shows when writing): one line, no traceback.
        where = exc.filename if exc.filename is not None else ""
        print(f"nightshow: error: {f'{where}: ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE


def output_file(path: str, example: str = "show.nshow") -> "Path":
    """Check, before any work, that a command can write the file `path`; the path as a `Path`.

    The file may exist (it is replaced atomically) and its directory may be missing (it is created), but
    the path must not be a directory and its nearest existing ancestor must be a writable directory.

    Args:
        path: the output file as given on the command line.
        example: a file name for the message when `path` is a directory.

    Raises:
        UserError: one line naming the path and what to give instead.
    """
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise UserError(f"{path}: is a directory; give a file name, e.g. {p / example}")
    _writable_ancestor(path, p.parent)
    return p


def output_directory(path: str) -> "Path":
    """Check, before any work, that a command can write files into the directory `path` (created if missing).

    Args:
        path: the output directory as given on the command line.

    Raises:
        UserError: one line naming the path and what to give instead.
    """
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{path}: exists and is not a directory; give a directory (it is created if missing)")
    _writable_ancestor(path, p)
    return p


def _writable_ancestor(path: str, start: "Path") -> None:
    """Raise UserError unless the nearest existing ancestor of `start` (itself included) is a writable directory."""
    import os

    a = start if str(start) else type(start)(".")
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise UserError(f"{path}: {a} is not a directory")
    if not os.access(a, os.W_OK | os.X_OK):
        raise UserError(f"{path}: cannot write in {a} (permission denied); choose another place")


class ProgressBar:
    """A one-line progress bar on stderr, shown only once a job has run for `delay_s`.

    Args:
        clock: monotonic clock, seconds.
        stream: where to draw; nothing is drawn unless it is a terminal.
        delay_s: how long to stay silent first.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, stream=None, delay_s: float = 1.0):
        self.clock = clock
        self.stream = stream if stream is not None else sys.stderr
        self.start = clock()
        self.delay_s = delay_s
        self.drawn = False
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, stage: str, fraction: float) -> None:
        """Report progress; draws the bar when enabled and the delay has passed."""
        if not self.enabled or self.clock() - self.start < self.delay_s:
            return
        width = 30
        filled = int(round(width * max(0.0, min(1.0, fraction))))
        line = f"\r[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}% {stage[:40]:<40}"
        self.stream.write(line)
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        """Erase the bar if one was drawn."""
        if self.drawn:
            self.stream.write("\r" + " " * 80 + "\r")
            self.stream.flush()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
