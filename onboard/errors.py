"""Errors of the onboard package."""

from __future__ import annotations


class OnboardError(Exception):
    """Base of onboard errors."""


class FaultSpecError(OnboardError, ValueError):
    """A `--fault` argument is malformed (names the argument and what is expected)."""
