"""Monte Carlo: reproducible cases, a local pool and a Dask LocalCluster giving the same answers."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from choreography.showfile import write_show
from onboard.montecarlo import make_cases, run_montecarlo, worst
from tests.conftest import ROOT


def _flown(results):
    """Everything but the CPU time, which varies from run to run."""
    return [{k: v for k, v in r.items() if k != "cpu_per_step_us"} for r in results]


CASES = make_cases(3, 1)


@pytest.fixture(scope="module")
def short_show(tmp_path_factory, simple4):
    out = tmp_path_factory.mktemp("mc") / "s.nshow"
    write_show(simple4, out)
    return str(out)


@pytest.fixture(scope="module")
def in_process(short_show):
    """`CASES` flown one after another in this process: what the pool and the cluster must reproduce."""
    return run_montecarlo(short_show, CASES, workers=1)


def test_cases_are_reproducible_and_in_range():
    a, b = make_cases(20, 7), make_cases(20, 7)
    assert a == b and make_cases(20, 8) != a
    for c in a:
        assert math.hypot(c.wind[0], c.wind[1]) <= 4.0 and abs(c.wind[2]) <= 1.0 and 0.85 <= c.alpha <= 1.0


def test_local_pool_runs_every_case(short_show, in_process):
    res = run_montecarlo(short_show, CASES, workers=2)
    assert [r["case"] for r in res] == [1, 2, 3]
    for r in res:
        assert r["min_distance_m"] >= 1.5 and r["rmse_m"] < 0.15 and not r["failsafes"] and r["cpu_per_step_us"] > 0
    assert worst(res)["case"] in (1, 2, 3)
    assert _flown(res) == _flown(in_process)                                     # deterministic per case


def test_dask_local_cluster_matches_the_local_pool(short_show, in_process):
    distributed = pytest.importorskip("distributed")
    cases = CASES[:2]
    # A real TCP scheduler on loopback, the address form `--scheduler tcp://HOST:PORT` takes.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  protocol="tcp://", host="127.0.0.1") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        res = run_montecarlo(short_show, cases, scheduler=cluster.scheduler_address)
    assert _flown(res) == _flown(in_process[:2])


def test_montecarlo_command(short_show, tmp_path):
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "montecarlo", short_show, "--cases", "2",
                          "--workers", "2", "--report", str(tmp_path / "mc.json")], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "worst case:" in res.stdout and (tmp_path / "mc.json").exists()
    bad = subprocess.run([sys.executable, "-m", "choreography.cli", "montecarlo", short_show, "--scheduler",
                          "tcp://127.0.0.1:1"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode == 2 and "cannot reach the Dask scheduler" in bad.stderr and "Traceback" not in bad.stderr
