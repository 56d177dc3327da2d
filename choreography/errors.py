"""Errors raised by the show compiler and the compiled-show reader.

Every class derives from :class:`ShowError` and from the matching builtin, so a
caller may catch either. Messages are one line that names the file, the item
and what to change; the CLI prints them as they are and exits with status 2.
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


class InfeasibleShowError(ShowError, ValueError):
    """The choreography is well formed but cannot be flown within the limits."""


class SeparationError(InfeasibleShowError):
    """Two airborne drones come closer than `safety.min_separation`."""


class ShowFileError(ShowError, ValueError):
    """A compiled `.nshow` file is unreadable, of an unknown version or tampered."""


class ContingencyError(SeparationError):
    """Some abort instant has no contingency route that is proven clear (or the plan cannot be built)."""
