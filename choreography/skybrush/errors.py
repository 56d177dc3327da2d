"""Errors raised while reading or writing Skybrush files.

Both derive from :class:`choreography.errors.ShowError` and from
`ValueError`, so the CLI prints them as one line with exit status 2.
"""

from __future__ import annotations

from ..errors import ShowError


class SkybrushFormatError(ShowError, ValueError):
    """A `.skyb`, `.skyc` or light program is malformed: the message names the file, the item and the byte or key."""


class SkybrushExportError(ShowError, ValueError):
    """A show cannot be written in a Skybrush format (a limit of the format is exceeded)."""
