"""Light effects compiled into colour keys: fields fixed in space, time effects, images, the LED grid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography import effects
from choreography.compile import compile_show
from choreography.errors import ShowSourceError
from choreography.source import parse_show

WHEEL = """\
[[formation]]
name = "wheel"
at = 20.0
hold = 20.0
shape = {{ kind = "circle", radius = 8.0, center = [0, 0, 20], plane = "xz" }}
lights = {lights}
motion = {{ kind = "rotate", axis = "y", turns = 0.5 }}
"""

STILL = """\
[[formation]]
name = "row"
at = 20.0
hold = 10.0
shape = {{ kind = "line", length = 12.0, center = [0, 0, 15] }}
lights = {lights}
"""


def _compile(write_show, text: str, **kw):
    return compile_show(parse_show(write_show(text, **kw)))


def _colors(show, t):
    """(T, N, 3) colours at times t."""
    return np.stack([lt.evaluate(np.atleast_1d(t)) for lt in show.lights], axis=1)


def test_fixed_field_stays_put_while_the_wheel_turns(write_show):
    fixed = _compile(write_show, WHEEL.format(lights='{ gradient = ["#ff0000", "#0000ff"], axis = "x", fixed = true }'))
    stuck = _compile(write_show, WHEEL.format(lights='{ gradient = ["#ff0000", "#0000ff"], axis = "x" }'))
    t = np.array([20.0, 30.0, 40.0])
    # Colours stuck to the drones do not change; the fixed field's colour follows each drone's x.
    assert np.ptp(_colors(stuck, t), axis=0).max() == 0
    c = _colors(fixed, t)
    assert np.ptp(c, axis=0).max() > 100
    for k, tt in enumerate(t):
        x = np.array([tr.evaluate(tt)[0] for tr in fixed.trajectories])
        # Red at the left edge, blue at the right edge of the wheel as it was reached: blue grows with x.
        order = np.argsort(x)
        assert np.all(np.diff(c[k, order, 2]) >= -3)          # within the fade tolerance
        assert np.all(np.abs(c[k, :, 0] + c[k, :, 2] - 255) <= 3)


def test_pulse_period_and_depth(write_show):
    show = _compile(write_show, STILL.format(lights='{ color = "#ff0000", effect = { kind = "pulse", period = 1.0, '
                                             'depth = 0.8 } }'))
    t = 20.0 + np.array([0.0, 0.5, 1.0, 1.5, 2.25])
    red = _colors(show, t)[:, 0, 0]
    assert red[0] == pytest.approx(255, abs=2) and red[2] == pytest.approx(255, abs=2)
    assert red[1] == pytest.approx(51, abs=2) and red[3] == pytest.approx(51, abs=2)
    assert red[4] == pytest.approx(255 * (1 - 0.8 * 0.5), abs=2)


def test_chase_runs_along_the_axis_and_along_the_order(write_show):
    for along in ('"x"', '"order"'):
        show = _compile(write_show, STILL.format(
            lights=f'{{ color = "#ffffff", effect = {{ kind = "chase", along = {along}, period = 4.0, width = 0.2 }} }}'))
        c = _colors(show, 20.0 + np.arange(0, 4, 0.02))[:, :, 0]       # (T, N)
        peaks = c.argmax(axis=0) * 0.02
        x = np.array([tr.evaluate(25.0)[0] for tr in show.trajectories])
        key = np.argsort(x) if along == '"x"' else np.arange(4)
        # The band reaches the drones one after the other, a quarter period apart.
        assert np.all(np.diff(peaks[key]) > 0.5)
        assert c.min() <= 3 and c.max() >= 250


def test_ramp_and_sparkle_are_deterministic(write_show):
    ramp = _compile(write_show, STILL.format(lights='{ color = "#ffffff", effect = { kind = "ramp", to = "#000000" } }'))
    assert _colors(ramp, 25.0)[0, 0, 0] == pytest.approx(127.5, abs=2)
    text = STILL.format(lights='{ color = "#000040", effect = { kind = "sparkle", rate = 2.0, flash = 0.2, '
                               'color = "#ffffff", seed = 3 } }')
    a, b = _compile(write_show, text), _compile(write_show, text)
    t = 20.0 + np.arange(0, 10, 0.02)
    ca, cb = _colors(a, t), _colors(b, t)
    assert np.array_equal(ca, cb)
    flashes = (ca[:, :, 0] > 200).sum(axis=0) * 0.02 / 0.2       # ~ time bright / flash length
    assert np.all(flashes > 2) and np.all(flashes < 60)
    other = _compile(write_show, text.replace("seed = 3", "seed = 4"))
    assert not np.array_equal(_colors(other, t), ca)


def test_keys_lie_on_the_led_grid_and_follow_the_effect(write_show):
    show = _compile(write_show, STILL.format(lights='{ color = "#ff8000", effect = { kind = "pulse", period = 0.7 } }'))
    for lt in show.lights:
        inner = (lt.t_s > 20.0) & (lt.t_s < 30.0)        # the keys of the effect, after the arrival key
        frames = lt.t_s[inner] / effects.FRAME_S
        assert np.allclose(frames, np.rint(frames), atol=1e-6)
        assert np.all(lt.fade_s[inner] >= effects.FRAME_S - 1e-9)
    t = 20.0 + np.arange(0, 10, 0.02)
    exact = 255 * (1 - 0.5 * (1 - np.cos(2 * np.pi * (t - 20.0) / 0.7)))
    assert np.abs(_colors(show, t)[:, 0, 0] - exact).max() <= effects.TOLERANCE_LEVELS + 0.6


def test_image_is_sampled_at_each_slot(write_show, tmp_path):
    import matplotlib.image as mpimg

    img = np.zeros((2, 4, 4))
    img[..., 3] = 1.0
    img[:, :2, 0] = 1.0          # left half red
    img[:, 2:, 2] = 1.0          # right half blue
    mpimg.imsave(tmp_path / "pic.png", img)
    show = _compile(write_show, STILL.format(lights='{ image = "pic.png" }'))
    c = _colors(show, 25.0)[0]
    x = np.array([tr.evaluate(25.0)[0] for tr in show.trajectories])
    left, right = x < 0, x > 0
    assert np.all(c[left, 0] > 200) and np.all(c[left, 2] < 60)
    assert np.all(c[right, 2] > 200) and np.all(c[right, 0] < 60)


def test_bad_effects_name_the_key(write_show):
    with pytest.raises(ShowSourceError, match=r"formation\[1\]\.lights\.effect\.kind: expected one of"):
        parse_show(write_show(STILL.format(lights='{ color = "red", effect = { kind = "wobble" } }')))
    with pytest.raises(ShowSourceError, match=r"lights\.fixed: a single colour"):
        parse_show(write_show(STILL.format(lights='{ color = "red", fixed = true }')))
    with pytest.raises(ShowSourceError, match=r"lights\.image: cannot read image"):
        parse_show(write_show(STILL.format(lights='{ image = "missing.png" }')))
    with pytest.raises(ShowSourceError, match=r"effect\.depth: expected a number <= 1"):
        parse_show(write_show(STILL.format(lights='{ color = "red", effect = { kind = "pulse", depth = 2 } }')))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0, 255), min_size=3, max_size=300), st.floats(0.5, 5.0))
def test_simplify_keeps_every_sample_within_tolerance(values, tol):
    t = np.arange(len(values)) * effects.FRAME_S
    c = np.repeat(np.array(values)[:, None], 3, axis=1)
    keep = effects.simplify(t, c, tol)
    assert keep[0] == 0 and keep[-1] == len(values) - 1 and np.all(np.diff(keep) > 0)
    recon = np.stack([np.interp(t, t[keep], c[keep, ch]) for ch in range(3)], axis=1)
    assert np.abs(recon - c).max() <= tol + 1e-9
