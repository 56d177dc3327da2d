"""The study's closed loop, its runs and table, and `nightshow study nmpc` end to end (a small version)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from choreography.cli import main
from onboard.montecarlo import make_cases
from onboard.nmpc import NmpcParams
from onboard.nmpc.scenarios import PAPER_WAYPOINTS, intersecting_scenario, waypoint_scenario
from onboard.nmpc.study import Run, StudyConfig, conclusions, plan_runs, run_one, simulate, summarise
from tests.conftest import ROOT

SMALL = StudyConfig(params=NmpcParams(horizon=8))
DESCENT = waypoint_scenario(PAPER_WAYPOINTS[:, -2:], "descent", mean_speed_mps=0.8, hold_start_s=0.0,
                            hold_end_s=2.0)
"""The paper's last leg: both UAVs land on finish points 0.5 m apart, inside d_s."""
WIND, ALPHA = (3.0, -1.0, 0.5), 0.9


@pytest.fixture(scope="module")
def descent():
    return {s: simulate(DESCENT, s, SMALL, WIND, ALPHA) for s in ("constraint", "cost", "corridor")}


def test_constraint_and_cost_keep_d_s_where_the_references_conflict(descent):
    ds = SMALL.params.safety_distance_m
    for s in ("constraint", "cost"):
        assert descent[s]["min_distance_m"] >= ds, s
        assert descent[s]["failures"] == 0
    assert descent["constraint"]["min_distance_m"] < ds + 0.03         # no further than it must


def test_the_corridor_stays_in_its_corridor_and_inside_d_s(descent):
    r = descent["corridor"]
    assert r["min_distance_m"] < SMALL.params.safety_distance_m
    assert r["max_axis_deviation_m"] <= SMALL.params.corridor_m
    assert r["rmse_m"] < min(descent["constraint"]["rmse_m"], descent["cost"]["rmse_m"])


def test_the_uav_with_the_right_of_way_keeps_its_path_whatever_the_other_does(descent):
    p = {s: descent[s]["trace"]["p"] for s in descent}
    assert np.allclose(p["constraint"][:, 1], p["corridor"][:, 1], atol=1e-6)
    assert np.allclose(p["cost"][:, 1], p["corridor"][:, 1], atol=1e-6)
    assert not np.allclose(p["constraint"][:, 0], p["corridor"][:, 0], atol=1e-3)
    assert descent["constraint"]["rmse_priority_m"] == pytest.approx(descent["corridor"]["rmse_priority_m"])


def test_the_trace_is_sampled_at_the_nmpc_rate(descent):
    tr = descent["constraint"]["trace"]
    steps = int(round(DESCENT.duration_s / SMALL.params.dt_s))
    assert tr["t_s"].shape == (steps,) and tr["p"].shape == (steps, 2, 3) and tr["cpu_ms"].shape == (steps, 2)
    assert tr["distance_m"].min() == pytest.approx(descent["constraint"]["min_distance_m"])
    assert (tr["cpu_ms"] > 0).all()


def test_the_constraint_resolves_the_crossing_the_corridor_does_not():
    cross = intersecting_scenario(1.0)
    assert simulate(cross, "constraint", SMALL)["min_distance_m"] >= SMALL.params.safety_distance_m
    assert simulate(cross, "corridor", SMALL)["min_distance_m"] < 0.05


def test_the_disturbance_estimate_removes_the_thrust_deficit_offset():
    plain = StudyConfig(params=NmpcParams(horizon=8, disturbance_gain=0.0))
    with_est = simulate(DESCENT, "corridor", SMALL, (0, 0, 0), 0.85)
    without = simulate(DESCENT, "corridor", plain, (0, 0, 0), 0.85)
    assert with_est["rmse_m"] < 0.6 * without["rmse_m"]


def test_runs_alternate_strategies_over_both_scenarios_and_the_cases():
    cfg = StudyConfig(cases=3, seed=4)
    runs = plan_runs(cfg)
    assert len(runs) == (2 + 3) * 3
    assert [r.strategy for r in runs[:6]] == ["constraint", "cost", "corridor"] * 2
    assert [(r.scenario, r.case) for r in runs[:6:3]] == [("waypoints", None), ("intersecting", None)]
    assert [r.case for r in runs[6::3]] == make_cases(3, 4)
    assert plan_runs(cfg) == runs                                   # reproducible from the seed


def _fake(strategy, case, d, rmse, cpu, dev=0.05, scenario="waypoints"):
    return {"strategy": strategy, "scenario": scenario, "case": case, "min_distance_m": d, "min_distance_t_s": 1.0,
            "rmse_m": rmse, "max_axis_deviation_m": dev, "cpu_ms": [cpu, cpu], "iterations": [3, 4],
            "failures": 0, "wind": [0, 0, 0], "alpha": 1.0}


def test_the_table_and_the_conclusions():
    results = []
    for s, d, rmse, cpu in (("constraint", 0.56, 0.03, 5.0), ("cost", 0.60, 0.06, 4.5), ("corridor", 0.50, 0.01, 4.0)):
        results += [_fake(s, 0, d, rmse, cpu), _fake(s, 0, d - 0.1 if s != "constraint" else 0.56, rmse, cpu,
                                                     scenario="intersecting")]
        results += [_fake(s, c, d + 0.01 * c, rmse, cpu) for c in (1, 2)]
    results[-1] = _fake("corridor", 2, 0.58, 0.01, 4.0, dev=0.31)
    out = summarise(results, StudyConfig(cases=2))
    t = out["strategies"]
    assert t["corridor"]["violations"] == 1 and t["corridor"]["min_distance_m"] == pytest.approx(0.51)
    assert t["corridor"]["worst_case"]["case"] == 1
    assert t["constraint"]["rmse_m"] == pytest.approx(0.03) and t["constraint"]["cpu_mean_ms"] == 5.0
    assert t["constraint"]["intersecting_min_distance_m"] == pytest.approx(0.56)
    verdict = {c["claim"]: c["reproduced"] for c in out["conclusions"]}
    assert verdict["the corridor has the lowest RMSE"] and verdict["the corridor has the lowest CPU time"]
    assert verdict["the corridor does not respect d_s"]
    assert not verdict["the corridor keeps the UAV within beta = 0.3 m of its reference on every axis"]
    assert verdict["the constraint strategy resolves intersecting paths"]
    t["constraint"]["violations"] = 2
    assert not {c["claim"]: c["reproduced"] for c in conclusions(t, NmpcParams())}[
        "the nonlinear constraint respects d_s = 0.55 m in every case"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "study", "nmpc", "--cases", "1", "--horizon", "6",
                          "--mean-speed", "2", "--workers", "2", "--seed", "3", "--report", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    return res, out


def test_study_command_writes_the_table_and_the_report(study):
    res, out = study
    assert res.returncode == 0, res.stderr
    assert "9 runs" in res.stdout and "report:" in res.stdout
    data = json.loads((out / "study.json").read_text())
    assert set(data["strategies"]) == {"constraint", "cost", "corridor"}
    for s, row in data["strategies"].items():
        for key in ("min_distance_m", "violations", "rmse_m", "max_axis_deviation_m", "cpu_mean_ms", "cpu_max_ms",
                    "intersecting_min_distance_m"):
            assert key in row and row[key] is not None, (s, key)
        assert row["cpu_max_ms"] >= row["cpu_mean_ms"] > 0
    assert data["strategies"]["constraint"]["violations"] == 0
    assert data["strategies"]["corridor"]["violations"] == 1
    assert len(data["runs"]) == 9 and all("trace" not in r for r in data["runs"])
    assert data["config"]["seed"] == 3 and data["config"]["horizon"] == 6
    page = (out / "report.html").read_text()
    assert page.count("<img") == 7 and "conclusions</h2>" in page
    assert len(data["conclusions"]) == 7 and page.count("reproduced</td>") == 7
    assert not list(out.glob("*.tmp"))


def test_study_runs_are_the_same_in_a_worker_and_here(study):
    _, out = study
    data = json.loads((out / "study.json").read_text())
    row = next(r for r in data["runs"] if r["strategy"] == "constraint" and r["case"] == 1)
    cfg = StudyConfig(params=NmpcParams(horizon=6), cases=1, seed=3, mean_speed_mps=2.0)
    here = run_one(Run("waypoints", "constraint", make_cases(1, 3)[0], cfg))
    assert here["min_distance_m"] == pytest.approx(row["min_distance_m"], abs=1e-5)
    assert here["rmse_m"] == pytest.approx(row["rmse_m"], abs=1e-5)


@pytest.mark.parametrize("args, message", [
    (["--cases", "-1"], "--cases must be 0 or more"),
    (["--strategies", "constraint,fmincon"], "--strategies 'constraint,fmincon'"),
    (["--horizon", "1"], "--horizon must be at least 2"),
    (["--mean-speed", "0"], "--mean-speed must be a speed > 0"),
    (["--workers", "0"], "--workers must be at least 1"),
])
def test_bad_study_arguments_are_one_line_and_status_2(tmp_path, capsys, args, message):
    assert main(["study", "nmpc", *args, "--report", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_a_report_path_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    assert main(["study", "nmpc", "--cases", "0", "--report", str(f)]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err


def test_the_study_on_a_dask_scheduler_is_the_local_study():
    distributed = pytest.importorskip("distributed")
    from onboard.nmpc.study import run_study

    cfg = StudyConfig(params=NmpcParams(horizon=4), cases=0, seed=3, mean_speed_mps=3.0, strategies=("corridor",))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  protocol="tcp://", host="127.0.0.1") as cluster:
        there = run_study(cfg, scheduler=cluster.scheduler_address)
        assert "run_one" in cluster.scheduler.task_prefixes              # the runs went through the scheduler
    here = run_study(cfg, workers=1)
    assert [(r["scenario"], r["min_distance_m"], r["rmse_m"]) for r in there["runs"]] == [
        (r["scenario"], r["min_distance_m"], r["rmse_m"]) for r in here["runs"]]
    assert [r["scenario"] for r in here["runs"]] == ["waypoints", "intersecting"]
