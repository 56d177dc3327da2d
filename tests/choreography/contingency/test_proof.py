"""The plan proven again from the file: a moved route, a bad window or a fast leg are all caught."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from choreography.compile import compile_show
from choreography.contingency.proof import Nominal, prove_departure, prove_plan
from choreography.showfile import write_show
from choreography.source import parse_show
from tests.conftest import ROOT, SIMPLE_FORMATIONS, show_text


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("p") / "s.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    return compile_show(parse_show(path))


def _with_shape(show, index, **change):
    plan = show.contingency
    shapes = list(plan.shapes)
    shapes[index] = dataclasses.replace(shapes[index], **change)
    return dataclasses.replace(show, contingency=dataclasses.replace(plan, shapes=tuple(shapes)))


def test_the_compiled_plan_proves_again(small):
    proof = prove_plan(small)
    assert proof.passed, proof.failure_lines(small.contingency)
    assert set(proof.closest) == {"single return", "fleet return", "single landing", "fleet landing"}


def test_a_route_moved_onto_another_drone_is_refuted(small):
    plan = small.contingency
    dep = plan.departures[int(plan.return_windows[1].picks[0])]
    shape = plan.shapes[dep.shape]
    wp = shape.waypoints.copy()
    wp[1, 1:-1] = wp[0, 1:-1]                     # drone 2 crosses where drone 1 does: at the same layer
    bad = _with_shape(small, dep.shape, waypoints=wp)
    proof = prove_plan(bad)
    assert not proof.passed
    lines = proof.failure_lines(bad.contingency, limit=50)
    assert any("fleet return" in x and "drone 1" in x and "drone 2" in x for x in lines), lines


def test_a_route_onto_a_drone_flying_the_show_fails_that_drone_alone(small):
    # Single departure: drone 2's first leg ends where drone 1 (flying the show) is at that instant; drone 2
    # is refuted, the others not.
    plan = small.contingency
    dep = plan.departures[int(plan.return_windows[1].picks[0])]
    shape = plan.shapes[dep.shape]
    leg = shape.legs[0]
    wp = shape.waypoints.copy()
    wp[1, 1:] = small.positions_at(dep.depart_s + leg.t0_s + leg.duration_s)[0]
    bad = _with_shape(small, dep.shape, waypoints=wp)
    single = prove_departure(Nominal(bad), dep.kind, dep.depart_s, bad.contingency.shapes[dep.shape],
                             plan.separation_m, limits=False)
    assert {f.drone for f in single.failures} == {1}
    assert not single.ok[1] and single.ok[[0, 2, 3]].all()


def test_the_fleet_proof_still_checks_a_route_against_a_drone_still_on_the_show(small):
    # Pairs of drones both still on the show are left to the show's proof; a pair with one of them on its
    # route is not: drone 2's route ends where drone 1, leaving later, still flies the show.
    from choreography.contingency.proof import prove_fleet
    from choreography.showfile.plan import PlanWindow

    plan = small.contingency
    rets = sorted({k for w in plan.return_windows for k in w.picks.tolist()}, key=lambda k: plan.departures[k].depart_s)
    a = rets[1]
    dep = plan.departures[a]
    leg = plan.shapes[dep.shape].legs[0]
    t_hit = dep.depart_s + leg.t0_s + leg.duration_s
    b = next(k for k in rets if plan.departures[k].depart_s > t_hit + 1.0)
    wp = plan.shapes[dep.shape].waypoints.copy()
    wp[1, 1:] = small.positions_at(t_hit)[0]
    bad = _with_shape(small, dep.shape, waypoints=wp)
    picks = np.full(small.n_drones, a)
    picks[0] = b
    window = PlanWindow(dep.depart_s - 1.0, dep.depart_s, picks)
    proof = prove_fleet(Nominal(bad), "return", 0, window, bad.contingency.departures, bad.contingency.shapes,
                        plan.separation_m)
    assert any({f.drone, f.other} == {0, 1} for f in proof.failures), proof.failures


def test_a_departure_before_its_window_closes_is_refused(small):
    plan = small.contingency
    deps = list(plan.departures)
    k = int(plan.landing_windows[-1].picks[0])
    deps[k] = dataclasses.replace(deps[k], depart_s=plan.landing_windows[-1].abort_from_s - 1.0)
    proof = prove_plan(dataclasses.replace(small, contingency=dataclasses.replace(plan, departures=tuple(deps))))
    assert not proof.passed and any("before the window's last abort instant" in x for x in proof.problems)


@pytest.mark.parametrize("faster", [3.0, 1.25])
def test_a_leg_too_fast_for_the_vehicle_is_refused(small, faster):
    plan = small.contingency
    dep = plan.departures[int(plan.return_windows[0].picks[0])]
    shape = plan.shapes[dep.shape]
    legs = list(shape.legs)
    legs[0] = dataclasses.replace(legs[0], breaks=legs[0].breaks / faster, coeffs=legs[0].coeffs *
                                  (faster ** np.arange(3, -1, -1))[:, None])          # the same leg, faster
    proof = prove_plan(_with_shape(small, dep.shape, legs=tuple(legs)))
    assert not proof.passed and any("exceeds the limit" in x for x in proof.failure_lines(limit=50))


def test_validate_fails_a_file_whose_plan_does_not_hold(small, tmp_path):
    plan = small.contingency
    dep = plan.departures[int(plan.return_windows[1].picks[0])]
    wp = plan.shapes[dep.shape].waypoints.copy()
    wp[1, 1:-1] = wp[0, 1:-1]
    out = tmp_path / "bad.nshow"
    write_show(_with_shape(small, dep.shape, waypoints=wp), out)
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "validate", str(out)], capture_output=True,
                         text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 1, res.stdout
    assert "FAIL contingency plan" in res.stdout and "FAIL contingency: fleet return" in res.stdout
    assert any(line.startswith(f"nightshow: {out}: contingency") for line in res.stderr.splitlines()), res.stderr
