"""Errors raised by the show compiler and the compiled-show reader.

Every class derives from :class:`ShowError` and from the matching builtin, so a
caller may catch either. Each message is one line that names the file, the
line, the item and what to change; an error holding several problems
(:class:`ShowSourceErrors`, or a compile refused on several checks) has one
such line per problem. The CLI prints every line with its prefix and exits
with status 2.
"""

from __future__ import annotations


class ShowError(Exception):
    """Base of every error the choreography package raises on bad input."""


class ShowSourceError(ShowError, ValueError):
    """A show source file (`shows/*.toml`) is malformed or inconsistent.

    Args:
        file: path of the show source as the user gave it.
        key: key path inside the file, e.g. ``formation[3].shape.radius``;
            empty when the error concerns the whole file.
        message: what was found and what is expected.
        line: 1-based line of the key in the file, when it could be located.
    """

    def __init__(self, file: str, key: str, message: str, line: int | None = None):
        self.file = file
        self.key = key
        self.line = line
        where = file if line is None else f"{file}:{line}"
        text = f"{where}: {key}: {message}" if key else f"{where}: {message}"
        super().__init__(text)


class ShowSourceErrors(ShowSourceError):
    """Several independent problems in one show source, reported together (one line each).

    Args:
        errors: the problems, in file order (nested lists are flattened). The first gives `file`, `key`
            and `line`.
    """

    def __init__(self, errors: "list[ShowSourceError] | tuple[ShowSourceError, ...]"):
        flat: list[ShowSourceError] = []
        for e in errors:
            flat.extend(e.errors if isinstance(e, ShowSourceErrors) else (e,))
        self.errors = tuple(flat)
        first = self.errors[0] if self.errors else ShowSourceError("", "", "")
        self.file, self.key, self.line = first.file, first.key, first.line
        Exception.__init__(self, "\n".join(str(e) for e in self.errors))


class InfeasibleShowError(ShowError, ValueError):
    """The choreography is well formed but cannot be flown within the limits."""


class SeparationError(InfeasibleShowError):
    """Two airborne drones come closer than `safety.min_separation`."""


class ShowFileError(ShowError, ValueError):
    """A compiled `.nshow` file is unreadable, of an unknown version or tampered."""


class ContingencyError(SeparationError):
    """Some abort instant has no contingency route that is proven clear (or the plan cannot be built).

    Args:
        message: the one-line message.
        span_s: the show times it concerns (a window's abort instants, or one departure instant twice), s;
            None when it concerns no instant (the pads). The compiler names the formation flown then from it.
    """

    def __init__(self, message: str, span_s: tuple[float, float] | None = None):
        super().__init__(message)
        self.span_s = span_s
