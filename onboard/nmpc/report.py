"""The study's report: `study.json` (the table) and one self-contained HTML page with the paper's plots.

The page is `report.html` (a `string.Template` next to this module) filled
with the table rows and matplotlib figures embedded as base64 PNG, so it
opens anywhere with no other files and no network.
"""

from __future__ import annotations

import base64
import html
import io
import json
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np

COLOURS = {"constraint": "#1f5fbf", "cost": "#0a7d32", "corridor": "#c46a00", "classical": "#666666"}


def study_json(summary: dict) -> dict:
    """What `study.json` holds: the table per strategy, the conclusions, the configuration and every case.

    Args:
        summary: `run_study`'s result (with "runs").

    Returns:
        {"strategies": {name: {"min_distance_m", "violations", "rmse_m", "max_axis_deviation_m",
        "cpu_mean_ms", "cpu_max_ms", "intersecting_min_distance_m", ...}}, "conclusions", "config",
        "wall_s", "runs": [per run, without traces]}.
    """
    runs = [{k: v for k, v in r.items() if k not in ("trace", "cpu_ms", "iterations")} for r in summary.get("runs", [])]
    for r in runs:
        for k in ("min_distance_m", "rmse_m", "rmse_priority_m", "max_axis_deviation_m", "cpu_mean_ms", "cpu_max_ms"):
            if r.get(k) is not None:
                r[k] = round(float(r[k]), 5)
    return {"strategies": summary["strategies"], "conclusions": summary["conclusions"], "config": summary["config"],
            "wall_s": summary.get("wall_s"), "runs": runs}


def write_report(summary: dict, directory: str | Path) -> tuple[Path, Path]:
    """Write `report.html` and `study.json` into `directory` (each through a temporary file and a rename).

    Args:
        summary: `run_study`'s result.
        directory: created if missing.

    Returns:
        (html path, json path).
    """
    from choreography.showfile import write_atomic

    out = Path(directory)
    page, data = out / "report.html", out / "study.json"
    text = render_html(summary)
    write_atomic(data, (json.dumps(study_json(summary), indent=1) + "\n").encode())
    write_atomic(page, text.encode())
    return page, data


def render_html(summary: dict) -> str:
    """The report page.

    Args:
        summary: `run_study`'s result (with "runs" and their traces).

    Returns:
        HTML text, figures embedded.
    """
    import matplotlib

    matplotlib.use("Agg")
    table, cfg, runs = summary["strategies"], summary["config"], summary.get("runs", [])
    strategies = list(table)
    mc = [r for r in runs if r["scenario"] == "waypoints" and r["case"]]
    ds = cfg["d_s_m"]
    guarded = [r for r in mc if r["strategy"] in ("constraint", "cost")] or mc
    worst = min(guarded, key=lambda r: r["min_distance_m"])["case"] if guarded else None
    good = None
    if mc:
        by_case: dict[int, list[float]] = {}
        for r in mc:
            by_case.setdefault(r["case"], []).append(r["rmse_m"])
        good = min(by_case, key=lambda c: float(np.mean(by_case[c])))
    rows = []
    for s in strategies:
        t = table[s]
        w = t["worst_case"]
        cells = [_num(t["min_distance_m"], 3), f"{t['violations']} of {t['cases']}", _num(t["rmse_m"], 4),
                 _num(t["max_axis_deviation_m"], 3), _num(t["cpu_mean_ms"], 2), _num(t["cpu_max_ms"], 1),
                 _num(t["iterations_mean"], 2), str(t["solver_failures"]), _num(t["intersecting_min_distance_m"], 3)]
        worst_cell = (f"case {w['case']}: {w['min_distance_m']:.3f} m at t = {w['t_s']:.1f} s (wind "
                      f"{', '.join(f'{v:.2f}' for v in w['wind'])} m/s, alpha {w['alpha']:.3f})") if w else "-"
        rows.append(f"<tr><td><b style='color:{COLOURS.get(s, '#000')}'>{_e(s)}</b></td>"
                    + "".join(f"<td class='num'>{c}</td>" for c in cells) + f"<td>{_e(worst_cell)}</td></tr>")
    concl = "".join(f"<tr><td>{_e(c['claim'])}</td><td class='{'pass' if c['reproduced'] else 'fail'}'>"
                    f"{'reproduced' if c['reproduced'] else 'NOT reproduced'}</td><td>{_e(c['evidence'])}</td></tr>"
                    for c in summary["conclusions"])
    params = "".join(f"<tr><th>{_e(k)}</th><td>{_e(str(v))}</td></tr>" for k, v in cfg.items())
    wt = next((r for r in mc if r["case"] == worst), None)
    page = Template(resources.files(__package__).joinpath("report.html").read_text(encoding="utf-8"))
    return page.substitute(
        subtitle=_e(f"{len(mc) // max(len(strategies), 1)} Monte Carlo cases (seed {cfg['seed']}), horizon "
                    f"{cfg['horizon']} x {cfg['dt_s']} s, d_s = {ds} m, S = {cfg['security_factor']:.0%}, "
                    f"beta = {cfg['beta_m']} m; study wall time {summary.get('wall_s', '?')} s"),
        n_cases=str(len(mc) // max(len(strategies), 1)), physics_hz="200", strategy_rows="".join(rows),
        conclusion_rows=concl, parameter_rows=params,
        fig_distance=_per_case(mc, strategies, "min_distance_m", "minimum distance (m)", ds, "d_s"),
        fig_cpu=_per_case(mc, strategies, "cpu_mean_ms", "mean CPU per solve (ms)"),
        fig_rmse=_per_case(mc, strategies, "rmse_m", "RMSE of UAV 1 (m)"),
        worst_case=str(worst), good_case=str(good),
        worst_text=_e(f"wind {wt['wind']} m/s, alpha {wt['alpha']}") if wt else "",
        fig_worst=_case_figure([r for r in mc if r["case"] == worst], strategies, ds) if worst else "",
        fig_good=_case_figure([r for r in mc if r["case"] == good], strategies, ds) if good else "",
        fig_intersecting=_case_figure([r for r in runs if r["scenario"] == "intersecting"], strategies, ds,
                                      top_view=True),
        fig_cpu_steps=_cpu_steps([r for r in runs if r["scenario"] == "waypoints" and not r["case"]], strategies))


def _per_case(mc: list[dict], strategies: list[str], key: str, ylabel: str, line: float | None = None,
              line_label: str = "") -> str:
    import matplotlib.pyplot as plt

    if not mc:
        return "<p>No Monte Carlo cases were run.</p>"
    fig, ax = plt.subplots(figsize=(11, 3.2))
    for s in strategies:
        rs = sorted((r for r in mc if r["strategy"] == s), key=lambda r: r["case"])
        ax.plot([r["case"] for r in rs], [r[key] for r in rs], "o-", ms=3.5, lw=1, color=COLOURS.get(s), label=s)
    if line is not None:
        ax.axhline(line, color="#c4121a", ls="--", lw=1, label=f"{line_label} = {line:g} m")
    ax.set_xlabel("test case")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _img(fig)


def _case_figure(rs: list[dict], strategies: list[str], ds: float, top_view: bool = False) -> str:
    """Distance over time, and the trajectories (3-D, or from above), for one case under every strategy."""
    import matplotlib.pyplot as plt

    if not rs:
        return ""
    fig = plt.figure(figsize=(11, 7.5))
    ax_d = fig.add_subplot(2, 1, 1)
    for s in strategies:
        r = next((r for r in rs if r["strategy"] == s), None)
        if r is not None:
            ax_d.plot(r["trace"]["t_s"], r["trace"]["distance_m"], lw=1.2, color=COLOURS.get(s), label=s)
    ax_d.axhline(ds, color="#c4121a", ls="--", lw=1, label=f"d_s = {ds:g} m")
    ax_d.set_ylim(0, max(3 * ds, 1.0))
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("distance between the UAVs (m)")
    ax_d.grid(alpha=0.3)
    ax_d.legend(loc="upper right", fontsize=8)
    for k, s in enumerate(strategies):
        r = next((r for r in rs if r["strategy"] == s), None)
        if r is None:
            continue
        p, ref = r["trace"]["p"], r["trace"]["ref"]
        if top_view:
            ax = fig.add_subplot(2, len(strategies), len(strategies) + k + 1)
            for i, ls in ((0, "-"), (1, "-")):
                ax.plot(ref[:, i, 0], ref[:, i, 1], ":", color="#999", lw=1)
                ax.plot(p[:, i, 0], p[:, i, 1], ls, lw=1.4, color=COLOURS.get(s) if i == 0 else "#444",
                        label=f"UAV {i + 1}")
            ax.set_aspect("equal")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
        else:
            ax = fig.add_subplot(2, len(strategies), len(strategies) + k + 1, projection="3d")
            for i in range(p.shape[1]):
                ax.plot(ref[:, i, 0], ref[:, i, 1], ref[:, i, 2], ":", color="#999", lw=1)
                ax.plot(p[:, i, 0], p[:, i, 1], p[:, i, 2], lw=1.4, color=COLOURS.get(s) if i == 0 else "#444",
                        label=f"UAV {i + 1}")
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            ax.set_zlabel("z")
        ax.set_title(f"{s} (min {r['min_distance_m']:.3f} m)", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return _img(fig)


def _cpu_steps(rs: list[dict], strategies: list[str]) -> str:
    import matplotlib.pyplot as plt

    if not rs:
        return ""
    fig, ax = plt.subplots(figsize=(11, 3.2))
    for s in strategies:
        r = next((r for r in rs if r["strategy"] == s), None)
        if r is not None:
            ax.plot(r["trace"]["t_s"], r["trace"]["cpu_ms"][:, 0], lw=0.9, color=COLOURS.get(s), label=f"{s} (UAV 1)")
    r = rs[0]
    ax.plot(r["trace"]["t_s"], r["trace"]["cpu_ms"][:, 1], lw=0.8, color=COLOURS["classical"],
            label="classical (UAV 2)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("CPU per solve (ms)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _img(fig)


def _img(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return f"<img alt='' src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"


def _num(v, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _e(text: str) -> str:
    return html.escape(str(text))
