"""The NMPC paper's study, reproduced: closed-loop runs of the prioritised distributed NMPC.

Each run flies a scenario's UAVs on the emulator's plant (`onboard.dynamics`,
RK4 at the vehicle's physics rate, the NMPC's input held over each sampling
interval), every UAV solving its own NMPC at the same instants with the
others' plans from the previous step (`exchange`): the UAV with the right of
way the classical NMPC, the others one avoidance strategy. The plant may
differ from the prediction model by a constant disturbance W = A w (a wind w
on the drag A) and a thrust efficiency alpha; the NMPC does not know them
(it estimates W from its prediction errors, `model.update_disturbance`).

A UAV that reaches the ground (z = 0) stops there. Distances and tracking
errors are measured at the physics rate (200 Hz), not only at the NMPC's
sampling instants.

The study: the waypoint scenario and the intersecting case undisturbed, then
the Monte Carlo cases (`onboard.montecarlo.make_cases`: random constant wind
and thrust efficiency) on the waypoint scenario, for each strategy, on a local
process pool or a Dask cluster; `summarise` turns the runs into the paper's
table and checks its conclusions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..dynamics import rk4_step
from ..montecarlo import Case, make_cases, map_cases
from ..params import G, VehicleParams
from .controller import AVOIDING, Nmpc
from .exchange import constant_velocity_prediction, gives_way, shifted_prediction
from .model import NmpcParams, update_disturbance
from .scenarios import Scenario, intersecting_scenario, paper_scenario

SCENARIOS = ("waypoints", "intersecting")


@dataclass(frozen=True)
class StudyConfig:
    """Everything a study depends on."""

    params: NmpcParams = NmpcParams()
    vehicle: VehicleParams = VehicleParams()
    cases: int = 50
    """Monte Carlo cases on the waypoint scenario."""
    seed: int = 0
    max_wind_mps: float = 4.0
    """Largest horizontal wind of a case (W = A w: 0.48 m/s^2 on the emulator's drag)."""
    alpha_range: tuple[float, float] = (0.85, 1.0)
    """Thrust efficiency of a case, uniform."""
    mean_speed_mps: float = 0.5
    """Mean speed of each scenario's longest leg."""
    strategies: tuple[str, ...] = AVOIDING
    """The avoidance strategies compared."""


@dataclass(frozen=True)
class Run:
    """One closed-loop run to do."""

    scenario: str
    """"waypoints" or "intersecting"."""
    strategy: str
    case: Case | None = None
    """A Monte Carlo case (its wind and alpha), or None: undisturbed."""
    config: StudyConfig = field(default_factory=StudyConfig)


def scenario_named(name: str, config: StudyConfig) -> Scenario:
    """The scenario of a run.

    Args:
        name: "waypoints" or "intersecting".
        config: for the mean speed.

    Raises:
        ValueError: an unknown name.
    """
    if name == "waypoints":
        return paper_scenario(config.mean_speed_mps)
    if name == "intersecting":
        return intersecting_scenario(config.mean_speed_mps)
    raise ValueError(f"scenario {name!r}: expected one of {', '.join(SCENARIOS)}")


def simulate(scenario: Scenario, strategy: str, config: StudyConfig, wind: tuple[float, float, float] = (0, 0, 0),
             alpha: float = 1.0, make_nmpc=Nmpc) -> dict:
    """Fly one scenario closed loop with every UAV's NMPC; metrics and a trace for the plots.

    Args:
        scenario: references and priorities.
        strategy: the avoidance strategy of every UAV that gives way.
        config: NMPC and vehicle parameters.
        wind: constant wind of the plant, m/s, show frame (W = A w).
        alpha: the plant's thrust efficiency.
        make_nmpc: builds each UAV's controller, `Nmpc`'s signature (a seam for `bench/nmpc.py`'s
            naive variants).

    Returns:
        {"min_distance_m", "min_distance_t_s", "rmse_m" (the avoiding UAVs), "rmse_priority_m",
        "max_axis_deviation_m" (avoiding UAVs, any axis), "cpu_ms" (per solve of the avoiding UAVs),
        "iterations", "failures", "max_slack", "trace": {"t_s", "p", "ref", "distance_m", "cpu_ms"}}.
    """
    p, veh = config.params, config.vehicle
    n_uav, n, dt = scenario.n_uav, p.horizon, p.dt_s
    way = gives_way(np.asarray(scenario.priority))
    avoiding = way.any(axis=1)
    ctrls = [make_nmpc(strategy if avoiding[i] else "classical", veh, p, int(way[i].sum())) for i in range(n_uav)]
    x = np.zeros((n_uav, 8))
    x[:, 0:3] = scenario.waypoints[:, 0]
    u = np.tile([G, 0.0, 0.0], (n_uav, 1))
    w_hat = np.zeros((n_uav, 3))
    grounded = x[:, 2] <= 0.0
    plans_x: list[np.ndarray | None] = [None] * n_uav
    winds = np.tile(np.asarray(wind, dtype=float), (n_uav, 1))
    alphas = np.full(n_uav, float(alpha))
    steps = int(round(scenario.duration_s / dt))
    sub = int(round(dt * veh.physics_hz))
    h = dt / sub
    pairs = [(i, j) for i in range(n_uav) for j in range(i + 1, n_uav)]
    t_trace, p_trace, ref_trace, d_trace, cpu_trace = [], [], [], [], []
    cpu, iters, failures, slack = [], [], 0, 0.0
    sq_err, sq_prio, n_err, n_prio, max_dev = 0.0, 0.0, 0, 0, 0.0
    d_min, d_min_t = math.inf, 0.0
    for k in range(steps):
        t = k * dt
        y_ref = scenario.reference(t + dt * np.arange(1, n + 1))
        for i in range(n_uav):
            if plans_x[i] is not None and not grounded[i] and p.disturbance_gain:
                w_hat[i] = update_disturbance(w_hat[i], x[i, 3:6], plans_x[i][1, 3:6], dt, p.disturbance_gain)
        # The information exchange: what each UAV planned at the previous step, seen one step on.
        seen = [shifted_prediction(plans_x[j], dt) if plans_x[j] is not None
                else constant_velocity_prediction(x[j], n, dt) for j in range(n_uav)]
        step_cpu = []
        for i in range(n_uav):
            others = [seen[j] for j in range(n_uav) if way[i, j]]
            plan = ctrls[i].solve(x[i], u[i], y_ref[i], np.stack(others) if others else None,
                                  neighbours_now=x[way[i], 0:3], disturbance=w_hat[i])
            u[i] = plan.u
            plans_x[i] = plan.x
            step_cpu.append(plan.cpu_s * 1e3)
            if avoiding[i]:
                cpu.append(plan.cpu_s * 1e3)
                iters.append(plan.iterations)
                failures += not plan.success
                slack = max(slack, plan.violation)
        # The plant, u held over the interval; a UAV at the ground stops there.
        pos = np.empty((sub, n_uav, 3))
        grounded[:] = False
        for s in range(sub):
            x = rk4_step(t + s * h, x, u, h, veh, alphas, winds)
            low = x[:, 2] <= 0.0
            if low.any():
                x[low, 2] = 0.0
                x[low, 3:6] = np.where(x[low, 5:6] < 0.0, 0.0, x[low, 3:6])
                grounded |= low
            pos[s] = x[:, 0:3]
        ref = scenario.reference(t + h * np.arange(1, sub + 1))[:, :, 0:3].transpose(1, 0, 2)   # (sub, n_uav, 3)
        err = pos - ref
        e2 = np.sum(err * err, axis=2)
        sq_err += float(e2[:, avoiding].sum())
        n_err += int(sub * avoiding.sum())
        sq_prio += float(e2[:, ~avoiding].sum())
        n_prio += int(sub * (~avoiding).sum())
        if avoiding.any():
            max_dev = max(max_dev, float(np.abs(err[:, avoiding]).max()))
        dists = np.stack([np.linalg.norm(pos[:, i] - pos[:, j], axis=1) for i, j in pairs], axis=1)
        step_min = dists.min(axis=1)
        s_min = int(np.argmin(step_min))
        if step_min[s_min] < d_min:
            d_min, d_min_t = float(step_min[s_min]), t + h * (s_min + 1)
        t_trace.append(t + dt)
        p_trace.append(x[:, 0:3].copy())
        ref_trace.append(ref[-1])
        d_trace.append(float(step_min.min()))
        cpu_trace.append(step_cpu)
    return {
        "min_distance_m": d_min, "min_distance_t_s": round(d_min_t, 3),
        "rmse_m": math.sqrt(sq_err / n_err) if n_err else None,
        "rmse_priority_m": math.sqrt(sq_prio / n_prio) if n_prio else None,
        "max_axis_deviation_m": max_dev,
        "cpu_ms": cpu, "iterations": iters, "failures": failures, "max_slack": slack,
        "trace": {"t_s": np.array(t_trace), "p": np.array(p_trace), "ref": np.array(ref_trace),
                  "distance_m": np.array(d_trace), "cpu_ms": np.array(cpu_trace)},
    }


def run_one(run: Run) -> dict:
    """Do one run (a top-level function, so a process pool or a Dask worker can call it).

    Args:
        run: scenario, strategy, case and configuration.

    Returns:
        `simulate`'s result with "scenario", "strategy", "case" (0: undisturbed), "wind", "alpha" and
        "cpu_mean_ms", "cpu_max_ms" added.
    """
    cfg = run.config
    sc = scenario_named(run.scenario, cfg)
    wind = run.case.wind if run.case is not None else (0.0, 0.0, 0.0)
    alpha = run.case.alpha if run.case is not None else 1.0
    out = simulate(sc, run.strategy, cfg, wind, alpha)
    out.update({"scenario": run.scenario, "strategy": run.strategy, "case": run.case.index if run.case else 0,
                "wind": [round(float(w), 3) for w in wind], "alpha": round(float(alpha), 4),
                "cpu_mean_ms": float(np.mean(out["cpu_ms"])) if out["cpu_ms"] else 0.0,
                "cpu_max_ms": float(np.max(out["cpu_ms"])) if out["cpu_ms"] else 0.0})
    return out


def plan_runs(config: StudyConfig) -> list[Run]:
    """Every run of a study: both scenarios undisturbed, then the Monte Carlo cases, each for every strategy.

    The strategies alternate run by run, so a machine that gets busier or quieter during the study
    weighs on every strategy's CPU figures alike.

    Args:
        config: the study's configuration (its seed draws the cases).
    """
    cases = make_cases(config.cases, config.seed, config.max_wind_mps, config.alpha_range)
    items = [("waypoints", None), ("intersecting", None)] + [("waypoints", c) for c in cases]
    return [Run(name, strategy, case, config) for name, case in items for strategy in config.strategies]


def run_study(config: StudyConfig, *, workers: int = 2, scheduler: str | None = None, progress=None) -> dict:
    """Run the whole study and summarise it.

    Args:
        config: what to run.
        workers: local processes (ignored with a scheduler).
        scheduler: Dask scheduler address, or None for the local pool.
        progress: optional callback(done, total).

    Returns:
        `summarise`'s dict, with "runs" (every run's result) and "wall_s".

    Raises:
        OnboardError: Dask asked for and not installed, or its scheduler unreachable.
    """
    runs = plan_runs(config)
    wall0 = time.perf_counter()
    results = map_cases(run_one, runs, workers=workers, scheduler=scheduler, progress=progress)
    summary = summarise(results, config)
    summary["wall_s"] = round(time.perf_counter() - wall0, 1)
    summary["runs"] = results
    return summary


def summarise(results: list[dict], config: StudyConfig) -> dict:
    """The paper's table per strategy and its conclusions checked.

    Args:
        results: `run_one` results (any order).
        config: the study's configuration.

    Returns:
        {"strategies": {name: {"min_distance_m", "violations", "rmse_m", "max_axis_deviation_m",
        "cpu_mean_ms", "cpu_max_ms", "intersecting_min_distance_m", "worst_case", ...}},
        "conclusions": [{"claim", "reproduced", "evidence"}], "config": {...}}.
    """
    p = config.params
    ds = p.safety_distance_m
    table = {}
    for s in config.strategies:
        mc = sorted((r for r in results if r["strategy"] == s and r["scenario"] == "waypoints" and r["case"]),
                    key=lambda r: r["case"])
        nominal = [r for r in results if r["strategy"] == s and r["scenario"] == "waypoints" and not r["case"]]
        inter = [r for r in results if r["strategy"] == s and r["scenario"] == "intersecting"]
        cases = mc or nominal
        cpu = np.concatenate([r["cpu_ms"] for r in cases]) if cases else np.zeros(1)
        sq = [r["rmse_m"] ** 2 for r in cases]
        worst = min(cases, key=lambda r: r["min_distance_m"]) if cases else None
        table[s] = {
            "min_distance_m": round(min(r["min_distance_m"] for r in cases), 4) if cases else None,
            "violations": sum(r["min_distance_m"] < ds for r in cases),
            "cases": len(cases),
            "rmse_m": round(math.sqrt(float(np.mean(sq))), 4) if sq else None,
            "max_axis_deviation_m": round(max(r["max_axis_deviation_m"] for r in cases), 4) if cases else None,
            "cpu_mean_ms": round(float(cpu.mean()), 3),
            "cpu_max_ms": round(float(cpu.max()), 3),
            "iterations_mean": round(float(np.mean(np.concatenate([r["iterations"] for r in cases]))), 2)
            if cases else None,
            "solver_failures": sum(r["failures"] for r in cases),
            "intersecting_min_distance_m": round(inter[0]["min_distance_m"], 4) if inter else None,
            "nominal_min_distance_m": round(nominal[0]["min_distance_m"], 4) if nominal else None,
            "nominal_rmse_m": round(nominal[0]["rmse_m"], 4) if nominal else None,
            "worst_case": ({"case": worst["case"], "wind": worst["wind"], "alpha": worst["alpha"],
                            "min_distance_m": round(worst["min_distance_m"], 4),
                            "t_s": worst["min_distance_t_s"]} if worst else None),
        }
    return {"strategies": table, "conclusions": conclusions(table, p),
            "config": {"cases": config.cases, "seed": config.seed, "max_wind_mps": config.max_wind_mps,
                       "alpha_range": list(config.alpha_range), "mean_speed_mps": config.mean_speed_mps,
                       "horizon": p.horizon, "dt_s": p.dt_s, "d_s_m": ds, "security_factor": p.security_factor,
                       "beta_m": p.corridor_m, "gamma_per_m": round(p.gamma_per_m, 3),
                       "collision_weight": p.collision_weight, "disturbance_gain": p.disturbance_gain}}


def conclusions(table: dict, params: NmpcParams) -> list[dict]:
    """The paper's conclusions, each checked against the table (only those whose strategies ran).

    Args:
        table: `summarise`'s per-strategy table.
        params: d_s and beta.

    Returns:
        [{"claim", "reproduced" (bool), "evidence"}].
    """
    ds, beta = params.safety_distance_m, params.corridor_m
    out = []

    def add(claim, ok, evidence):
        out.append({"claim": claim, "reproduced": bool(ok), "evidence": evidence})

    for s, label in (("constraint", "the nonlinear constraint"), ("cost", "the cost term")):
        if s in table:
            r = table[s]
            add(f"{label} respects d_s = {ds:g} m in every case", r["violations"] == 0,
                f"closest {r['min_distance_m']:.3f} m, {r['violations']} of {r['cases']} cases inside d_s")
    if "corridor" in table:
        r = table["corridor"]
        add(f"the corridor does not respect d_s", r["violations"] > 0,
            f"closest {r['min_distance_m']:.3f} m, {r['violations']} of {r['cases']} cases inside d_s")
        add(f"the corridor keeps the UAV within beta = {beta:g} m of its reference on every axis",
            r["max_axis_deviation_m"] <= beta, f"largest deviation on an axis {r['max_axis_deviation_m']:.3f} m")
        others = [s for s in table if s != "corridor"]
        if others:
            rm = {s: table[s]["rmse_m"] for s in table}
            add("the corridor has the lowest RMSE", all(rm["corridor"] < rm[s] for s in others),
                ", ".join(f"{s} {rm[s]:.4f} m" for s in table))
            cpu = {s: table[s]["cpu_mean_ms"] for s in table}
            add("the corridor has the lowest CPU time", all(cpu["corridor"] < cpu[s] for s in others),
                ", ".join(f"{s} {cpu[s]:.2f} ms" for s in table) + " per solve (mean)")
    if "constraint" in table and table["constraint"]["intersecting_min_distance_m"] is not None:
        d = table["constraint"]["intersecting_min_distance_m"]
        add("the constraint strategy resolves intersecting paths", d >= ds, f"closest {d:.3f} m on the crossing")
    return out
