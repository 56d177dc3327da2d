"""Avoidance in the show: who gives way, the plans the cascade tracks, the exchange, and the demonstration show."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.nmpc.fleet import Broadcast, FleetAvoidance, advance, hermite
from onboard.params import AvoidanceParams, VehicleParams
from tests.conftest import ROOT

PR = AvoidanceParams(horizon=12)
N, DT = PR.horizon, PR.dt_s
TAU = DT * np.arange(1, N + 1)


def test_advance_moves_a_prediction_on_and_extends_it():
    q = np.column_stack([np.arange(1.0, N + 1), np.zeros(N), np.zeros(N)])
    assert np.array_equal(advance(q, 0), q)
    a = advance(q, 3)
    assert np.allclose(a[:, 0], np.arange(4.0, N + 4))
    early = advance(q, -2)                                    # from a clock ahead: its first point held
    assert np.allclose(early[:, 0], [1.0, 1.0] + list(np.arange(1.0, N - 1)))


@settings(max_examples=40, deadline=None)
@given(p0=st.lists(st.floats(-5, 5), min_size=3, max_size=3), v0=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       p1=st.lists(st.floats(-5, 5), min_size=3, max_size=3), v1=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       s=st.floats(0.01, 0.99))
def test_hermite_meets_the_nodes_and_its_derivatives_agree(p0, v0, p1, v1, s):
    p0, v0, p1, v1 = map(np.array, (p0, v0, p1, v1))
    a, va, _ = hermite(p0, v0, p1, v1, 0.0, DT)
    b, vb, _ = hermite(p0, v0, p1, v1, 1.0, DT)
    assert np.allclose(a, p0) and np.allclose(va, v0) and np.allclose(b, p1) and np.allclose(vb, v1)
    e = 1e-6
    pm, vm, am = hermite(p0, v0, p1, v1, s, DT)
    pp, vp, _ = hermite(p0, v0, p1, v1, s + e, DT)
    assert np.allclose((pp - pm) / (e * DT), vm, atol=1e-2 * (1 + np.abs(vm).max()))
    assert np.allclose((vp - vm) / (e * DT), am, atol=1e-2 * (1 + np.abs(am).max()))


class Pair:
    """Drone 1 flies +x at 1 m/s along y = 0; drone 2 hovers at `where` (stuck, or on its plan)."""

    def __init__(self, where=(6.0, 0.0, 10.0), stuck=True, params=PR):
        self.av = FleetAvoidance(np.array([1, 2]), 2.0, params, VehicleParams())
        self.where = np.array(where)
        self.stuck = stuck
        self.p = np.array([[0.0, 0.0, 10.0], where])
        self.t = 100.0

    def refs(self, t):
        p1 = np.array([1.0 * (t - 100.0), 0.0, 10.0])
        return np.stack([p1, self.where]), np.array([[1.0, 0, 0], [0, 0, 0]])

    def ahead(self):
        out = np.zeros((2, N, 6))
        for i, tau in enumerate(TAU):
            p, v = self.refs(self.t + tau)
            out[:, i, 0:3], out[:, i, 3:6] = p, v
        return out

    def step(self):
        """One tick; drone 1 then flies exactly what the avoidance gives it over the next 0.1 s."""
        p, v = self.refs(self.t)
        ref = (p, v, np.zeros((2, 3)))
        self.av.tick(self.t, self.p, np.array([v[0], v[1]]), np.zeros((2, 2)), self.ahead, ref,
                     np.array([True, not self.stuck]), np.array([False, self.stuck]), np.array([True, True]))
        self.av.end_tick()
        self.t += DT
        pp, _, _ = self.av.reference(self.t - 1e-9, p, v, np.zeros((2, 3)))
        self.p = np.array([pp[0], self.where])


def test_nothing_happens_while_every_drone_is_on_its_plan():
    pair = Pair(where=(0.0, 3.0, 10.0), stuck=False)          # 3 m abeam, both on their plans
    for _ in range(20):
        pair.step()
    assert pair.av.solves == 0 and not pair.av.engaged.any() and not pair.av.outbox


def test_a_drone_gives_way_to_a_stuck_one_then_rejoins_its_path():
    pair = Pair()
    dist, engaged, busy = [], [], []
    for _ in range(150):
        pair.step()
        dist.append(np.linalg.norm(pair.p[0] - pair.where))
        engaged.append(bool(pair.av.engaged[0]))
        busy.append(bool(pair.av.neighbours[0]))
    assert pair.av.failures == 0 and pair.av.solves > 0
    assert min(dist) >= 2.0 + PR.margin_m - 0.02               # kept clear by the constraint's distance
    assert any(engaged) and not pair.av.engaged[1]            # the stuck drone never gives way
    assert pair.av.neighbours[0] == [] and not engaged[-1]    # released once past and back on its path
    assert pair.p[0][0] > pair.where[0] + 3.0                 # and it went on
    assert [e[2] for e in pair.av.events][0] == "gives way to drone(s) 2"
    assert "back on its path" in [e[2] for e in pair.av.events]
    # Released only after release_s with nobody near (and its plan back on the path).
    last_busy = max(i for i, b in enumerate(busy) if b)
    released = engaged.index(False, last_busy)
    assert (released - last_busy) * DT >= PR.release_s - 1e-9


def test_a_drone_on_its_plan_ignores_one_that_flies_its_plan_too():
    # Drone 1 engaged but on its path broadcasts (not off its plan): drone 2, on its own plan 3 m away, does not
    # engage, though it would give way to drone 1 if drone 1 were off its plan.
    pair = Pair(where=(0.0, 3.0, 10.0), stuck=False, params=AvoidanceParams(horizon=N, always=True))
    for _ in range(10):
        pair.step()
    assert pair.av.engaged[0] and pair.av.neighbours[1] == []
    b = {x.drone: x for x in pair.av.outbox}
    assert 1 in b and not b[1].off_plan
    assert pair.av.solves == 2 * 10                          # both fly their NMPC plans, neither gives way
    assert [e[2] for e in pair.av.events][:2] == ["flies its NMPC plan"] * 2

def test_the_broadcasts_say_who_is_off_its_plan():
    pair = Pair()
    pair.step()
    b = {x.drone: x for x in pair.av.outbox}
    assert b[2].right_of_way and b[2].off_plan
    assert b[2].positions.shape == (N, 3) and np.allclose(b[2].positions, pair.where)


def test_without_the_right_of_way_the_higher_number_gives_way():
    # Drone 2 is off its plan (a gust put it 1 m off, on drone 1's line): drone 1 ranks higher and keeps going.
    pair = Pair(where=(4.0, 0.0, 10.0), stuck=False)
    ref_2 = np.array([4.0, 1.0, 10.0])
    pair.refs = lambda t: (np.stack([[1.0 * (t - 100.0), 0.0, 10.0], ref_2]), np.array([[1.0, 0, 0], [0, 0, 0]]))
    gave = []
    for _ in range(15):
        pair.step()
        assert not pair.av.engaged[0]                          # drone 1 never gives way to drone 2
        gave.append(list(pair.av.neighbours[1]))
    assert [1] in gave                                         # drone 2 gives way to drone 1's compiled path


def test_received_broadcasts_newer_wins_and_stale_ones_expire():
    av = FleetAvoidance(np.array([1]), 2.0, PR, VehicleParams())
    q = np.zeros((N, 3))
    av.receive(Broadcast(7, 10.0, q + 1, True))
    av.receive(Broadcast(7, 9.9, q + 2, True))                 # late and older: ignored
    assert av.seen[7].t0_utc == 10.0
    assert set(av._visible(10.5)) == {7}
    assert np.allclose(av._visible(10.5)[7], 1.0)
    assert av._visible(10.0 + DT * N) == {} and 7 not in av.seen
    # From a clock ahead of ours (a neighbour whose emulation runs ahead): used, its first point held.
    av.receive(Broadcast(8, 20.0, np.tile([0.0, 0.0, 5.0], (N, 1)) + np.arange(N)[:, None] * [1.0, 0, 0], False))
    early = av._visible(19.8)[8]
    assert np.allclose(early[:3, 0], [0.0, 0.0, 0.0]) and np.allclose(early[3:, 0], np.arange(1.0, N - 2))


@pytest.fixture(scope="module")
def line6(tmp_path_factory):
    out = tmp_path_factory.mktemp("line6") / "line6.nshow"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", "shows/line6-shift.toml", "-o", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out


@pytest.mark.parametrize("avoid", ["none", "nmpc"])
def test_a_stuck_drone_in_the_path_of_a_transition(line6, tmp_path, avoid):
    # Drone 5 stops at x = -4 as the line steps on; drone 1 is flying to x = -4.
    rep = tmp_path / "r.json"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "emulate", str(line6), "--batch", "--fault",
                          "5:stuck=15@19", "--avoid", avoid, "--report", str(rep)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    # Without avoidance the run is unsafe and says so (exit 1); with it the run passes.
    assert res.returncode == (1 if avoid == "none" else 0), res.stderr
    r = json.loads(rep.read_text())
    assert "flown separation: " in res.stdout
    assert ("UNSAFE: drones 1 and 5" in res.stdout) == (avoid == "none")
    assert all(d["final_state"] == "landed" for d in r["drones"].values())
    if avoid == "none":
        assert r["min_separation_flown_m"] < 0.5 and r["min_separation_pair"] == [1, 5]
        assert "avoidance" not in r
    else:
        assert r["min_separation_flown_m"] >= 2.0
        av = r["avoidance"]
        assert "1" in av["engaged_s"] and "5" in av["engaged_s"] and av["solver_failures"] == 0
        assert "avoidance (nmpc" in res.stdout and "drones that gave way: 1 (" in res.stdout
        first = next(e for e in av["events"] if e["drone"] == 1)
        assert "gives way to drone(s) 5" in first["what"]


def test_a_stuck_drone_never_gives_way_even_to_a_drone_in_a_precaution(line6):
    # Drone 1 loses RTK next to stuck drone 5 and flies home (a precaution: it outranks 5); 5 cannot move.
    from choreography.showfile import read_show
    from onboard.batch import T1_UTC
    from onboard.faults import parse_fault
    from onboard.vehicle import Fleet, FleetConfig

    show = read_show(line6)
    cfg = FleetConfig(faults=(parse_fault("5:stuck=15@19"), parse_fault("1:rtk_loss@19.5")), avoid="nmpc")
    fleet = Fleet(show, [1, 5], cfg, T1_UTC, T1_UTC + show.segments.takeoff_end_s)
    moved, near = 0.0, np.inf
    while fleet.show_time_of(fleet.t) < 30.0:
        fleet.step()
        if fleet.stuck_until[1] > fleet.t:
            moved = max(moved, float(np.linalg.norm(fleet.x[1, 0:3] - fleet.stuck_at[1])))
            near = min(near, float(np.linalg.norm(fleet.x[0, 0:3] - fleet.x[1, 0:3])))
    assert fleet.rank[0] > 0 and near < fleet.avoidance.distance_m + fleet.avoidance.params.activation_m
    assert fleet.avoidance.engaged_ticks[1] == 0 and moved < 0.3


def test_a_drone_ordered_to_hold_in_the_path_of_another_has_the_right_of_way(line6):
    # The operator holds drone 5 as the line steps on: it brakes and hovers at x = -4, where drone 1 flies to.
    from choreography.showfile import read_show
    from onboard.batch import T1_UTC
    from onboard.vehicle import M, Fleet, FleetConfig

    show = read_show(line6)
    fleet = Fleet(show, [1, 5], FleetConfig(avoid="nmpc"), T1_UTC, T1_UTC + show.segments.takeoff_end_s)
    near = np.inf
    while fleet.show_time_of(fleet.t) < 28.0:
        fleet.step()
        if fleet.show_time_of(fleet.t) >= 19.0 and fleet.mode[1] != M["position_hold"]:
            assert fleet.command_hold(np.array([False, True])) is None
        near = min(near, float(np.linalg.norm(fleet.x[0, 0:3] - fleet.x[1, 0:3])))
    assert fleet.mode[1] == M["position_hold"]
    assert near >= show.min_separation_m
    assert fleet.avoidance.engaged_ticks[0] > 0 and fleet.avoidance.engaged_ticks[1] == 0
