"""The compile progress bar: silent for the first second, then drawn on a terminal only."""

from __future__ import annotations

import io

from choreography.cli import ProgressBar


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_bar_waits_one_second_then_draws_and_erases():
    clock, out = _Clock(), _Tty()
    bar = ProgressBar(clock=clock, stream=out)
    bar("formation 1/3", 0.2)
    assert out.getvalue() == ""           # under a second: nothing
    clock.t += 1.5
    bar("formation 2/3", 0.5)
    assert "50.0%" in out.getvalue() and "formation 2/3" in out.getvalue()
    bar.close()
    assert out.getvalue().endswith("\r")


def test_bar_stays_silent_when_not_a_terminal():
    clock, out = _Clock(), io.StringIO()
    bar = ProgressBar(clock=clock, stream=out)
    clock.t += 5
    bar("x", 0.9)
    bar.close()
    assert out.getvalue() == ""
