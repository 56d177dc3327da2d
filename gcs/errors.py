"""Errors of the ground station tools: bad input the operator can fix (one line, exit status 2)."""

from __future__ import annotations


class GcsError(ValueError):
    """A ground station flag or file is wrong; the message names it and what to change."""
