"""Render a :class:`~choreography.report.ShowReport` as one self-contained HTML page.

Plots are drawn with matplotlib (Agg) and embedded as base64 PNG, so the file
opens anywhere with no other files and no network.
"""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

from .report import ShowReport
from .showfile.model import Show

_CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #1d1d1f; }
h1 { margin-bottom: 0; } .sub { color: #666; margin-top: .2em; }
h2 { border-bottom: 1px solid #ddd; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0; } td, th { padding: .25em .7em; border-bottom: 1px solid #eee; text-align: left; }
th { background: #f5f5f7; } .pass { color: #0a7d32; font-weight: 600; } .fail { color: #c4121a; font-weight: 600; }
.warn { color: #b26a00; font-weight: 600; } .info { color: #555; font-weight: 600; } img { max-width: 100%; } .verdict { font-size: 1.3em; padding: .5em 1em; display: inline-block; border-radius: 6px; }
.verdict.pass { background: #e3f6e8; } .verdict.fail { background: #fde8e8; }
"""


def render_html(show: Show, report: ShowReport) -> str:
    """The report page.

    Args:
        show: the compiled show.
        report: its analysis.

    Returns:
        HTML text, images embedded.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{_e(show.name)} - validation report</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>{_e(show.name)}</h1><p class='sub'>{show.n_drones} drones, {show.duration_s:.1f} s, "
             f"{len(show.formations)} formations; source sha256 {show.source_sha256[:16]}; origin "
             f"{show.origin.lat_deg:.7f} N {show.origin.lon_deg:.7f} E</p>"]
    verdict = "pass" if report.passed else "fail"
    parts.append(f"<p class='verdict {verdict}'>{'PASSED' if report.passed else 'FAILED'}: "
                 f"{sum(c.passed for c in report.checks)} of {len(report.checks)} checks pass</p>")
    if not show.validation.passed:
        parts.append("<p class='fail'>This file was written with --force and is marked invalid.</p>")
    parts.append("<table><tr><th>check</th><th>result</th><th>kind</th><th>measured</th></tr>")
    for c in report.checks:
        cls = "info" if c.info else ("pass" if c.passed else ("fail" if c.hard else "warn"))
        word = "listed" if c.info else ("pass" if c.passed else ("FAIL" if c.hard else "warning"))
        kind = "residual risk" if c.info else ("hard" if c.hard else "advisory")
        parts.append(f"<tr><td>{_e(c.name)}</td><td class='{cls}'>{word}</td><td>{kind}"
                     f"</td><td>{_e(c.summary)}</td></tr>")
    parts.append("</table>")

    # 1. Separation.
    t = report.times_s
    fig, ax = plt.subplots(figsize=(11, 3.4))
    ax.plot(t, report.min_distance_m, lw=1, color="#1f5fbf", label="closest pair (frames)")
    ax.axhline(show.min_separation_m, color="#c4121a", ls="--", lw=1, label=f"required {show.min_separation_m:g} m")
    for e in show.validation.closest:
        ax.plot(e.t_s, e.distance_m, "v", color="#b26a00", ms=5)
    _shade_phases(ax, show)
    ax.set_xlabel("show time (s)")
    ax.set_ylabel("m")
    ax.set_ylim(0, max(show.min_separation_m * 3, float(np.nanpercentile(report.min_distance_m, 95)) * 1.2))
    ax.legend(loc="upper right")
    ax.set_title("Fleet-wide minimum distance (markers: the compiler's exact closest encounters)")
    parts.append("<h2>Separation</h2>" + _img(fig))
    parts.append("<table><tr><th>#</th><th>drones</th><th>t (s)</th><th>distance (m)</th><th>phase</th></tr>")
    for k, e in enumerate(show.validation.closest, 1):
        parts.append(f"<tr><td>{k}</td><td>{e.drone_a} - {e.drone_b}</td><td>{e.t_s:.2f}</td>"
                     f"<td>{e.distance_m:.3f}</td><td>{_e(e.phase)}</td></tr>")
    parts.append("</table>")

    # 2. Dynamics.
    lim = show.limits
    d = report.dynamics
    fig, axes = plt.subplots(1, 5, figsize=(12, 2.8))
    for ax, (label, arr, limit) in zip(axes, (("horizontal speed m/s", d.speed_xy, lim.max_speed_xy_mps),
                                              ("climb m/s", d.climb, lim.max_speed_up_mps),
                                              ("descent m/s", d.descent, lim.max_speed_down_mps),
                                              ("acceleration m/s^2", d.accel, lim.max_accel_mps2),
                                              ("jerk m/s^3", d.jerk, lim.max_jerk_mps3))):
        ax.hist(arr, bins=20, range=(0.0, 1.05 * max(limit, float(arr.max()))), color="#1f5fbf")
        ax.axvline(limit, color="#c4121a", ls="--")
        ax.set_title(label, fontsize=9)
        ax.set_yticks([])
    fig.suptitle("Per-drone peaks against the limits (red)", fontsize=10)
    parts.append("<h2>Dynamics</h2>" + _img(fig))
    parts.append("<table><tr><th>quantity</th><th>limit</th><th>worst drones (peak)</th></tr>")
    for label, arr, limit in (("horizontal speed (m/s)", d.speed_xy, lim.max_speed_xy_mps),
                              ("climb (m/s)", d.climb, lim.max_speed_up_mps),
                              ("descent (m/s)", d.descent, lim.max_speed_down_mps),
                              ("acceleration (m/s^2)", d.accel, lim.max_accel_mps2),
                              ("jerk (m/s^3)", d.jerk, lim.max_jerk_mps3)):
        worst = np.argsort(-arr)[:5]
        parts.append(f"<tr><td>{label}</td><td>{limit:g}</td><td>"
                     + ", ".join(f"{i + 1} ({arr[i]:.2f})" for i in worst) + "</td></tr>")
    parts.append("</table>")

    # 3. Space.
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    pos = report.positions
    gf = show.geofence
    views = (("top (x, y)", 0, 1), ("side (y, z)", 1, 2), ("front (x, z)", 0, 2))
    for ax, (title, a, b) in zip(axes, views):
        for i in range(show.n_drones):
            ax.plot(pos[:, i, a], pos[:, i, b], lw=0.5, alpha=0.6)
        for box, color, name in ((gf.performance_m, "#1f5fbf", "performance"), (gf.soft_m, "#0a7d32", "soft"),
                                 (gf.hard_m, "#c4121a", "hard"), (report.margins.safety_box_m, "#888", "safety")):
            _box(ax, box, a, b, color, name)
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="lower left", fontsize=7)
    parts.append("<h2>Space</h2>" + _img(fig))

    # 4. Geofence margins.
    m = report.margins
    parts.append("<h2>Geofence margins (paper 7.3.1)</h2><table>"
                 f"<tr><td>breach confirmation</td><td>{m.confirm_s:g} s (5 samples at 10 Hz)</td></tr>"
                 f"<tr><td>breach ground speed + wind</td><td>{m.breach_speed_mps:g} + {m.wind_mps:g} m/s</td></tr>"
                 f"<tr><td>drift while confirming</td><td>{m.confirm_drift_m:.2f} m</td></tr>"
                 f"<tr><td>braking at {m.decel_mps2:g} m/s^2</td><td>{m.braking_drift_m:.2f} m</td></tr>"
                 f"<tr><td>worst drift past the soft fence</td><td>{m.soft_drift_m:.2f} m horizontal, "
                 f"{m.soft_drift_vertical_m:.2f} m vertical</td></tr>"
                 f"<tr><td>soft -> hard margin</td><td>{m.soft_to_hard_m[0]:g} m horizontal, {m.soft_to_hard_m[1]:g} m "
                 f"vertical</td></tr>"
                 f"<tr><td>fall after termination</td><td>{m.termination_drift_m:.2f} m</td></tr>"
                 f"<tr><td>computed safety boundary</td><td>{m.safety_box_m[0]:g} x {m.safety_box_m[1]:g} x "
                 f"{m.safety_box_m[2]:g} m</td></tr></table>")

    # 5. Endurance.
    fig, ax = plt.subplots(figsize=(11, 2.8))
    idx = np.arange(1, show.n_drones + 1)
    ax.bar(idx, report.energy_s, color="#1f5fbf", label="energy estimate (hover-s)")
    ax.plot(idx, report.flight_s, "k_", ms=8, label="flight time (s)")
    ax.axhline(lim.endurance_s, color="#c4121a", ls="--", label=f"endurance {lim.endurance_s:g} s")
    ax.set_xlabel("drone")
    ax.legend(loc="lower right", fontsize=8)
    parts.append("<h2>Endurance</h2>" + _img(fig)
                 + "<p>Energy estimate: power relative to hover 1 + 0.15 (v_xy / V_xy)^2 + 0.25 max(v_z, 0) / V_up "
                   "+ 0.1 |a| / A, integrated over the flight (hover-seconds).</p>")

    # 6. Contingency.
    parts += _contingency_section(show, report, plt)

    # 7. Lights.
    fig, ax = plt.subplots(figsize=(11, max(1.5, 0.12 * show.n_drones + 0.8)))
    strip = np.clip(report.colors.transpose(1, 0, 2) / 255.0, 0, 1)
    ax.imshow(strip, aspect="auto", interpolation="nearest",
              extent=(report.times_s[0], report.times_s[-1], show.n_drones + 0.5, 0.5))
    ax.set_xlabel("show time (s)")
    ax.set_ylabel("drone")
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    parts.append("<h2>Lights</h2>" + _img(fig))
    parts.append("</body></html>")
    return "\n".join(parts)


_SCENARIO_COLOURS = {"single return": "#1f5fbf", "fleet return": "#7b2cbf", "single landing": "#0a7d32",
                     "fleet landing": "#b26a00"}


def _contingency_section(show: Show, report: ShowReport, plt) -> list[str]:
    """Per scenario the closest approach and where; clearance over show time; the residual risk."""
    plan = show.contingency
    proof = report.contingency
    out = ["<h2>Contingency plan (paper 7.2.2)</h2>"]
    if plan is None:
        return out + ["<p class='fail'>The file carries no contingency plan.</p>"]
    out.append(f"<p>A drone that aborts keeps flying the show until its window's departure, then flies the stored "
               f"route: home to its pad, or down to the ground. Proven in continuous time to "
               f"{plan.separation_m:g} m for one drone leaving while the others fly on (single) and for every drone "
               f"leaving at once (fleet). {len(plan.return_windows)} return-home and {len(plan.landing_windows)} "
               f"safety-landing windows; longest wait {plan.max_delay_s('return'):.1f} s and "
               f"{plan.max_delay_s('landing'):.1f} s.</p>")
    fig, ax = plt.subplots(figsize=(11, 3.4))
    top = 0.0
    for kind in ("return", "landing"):
        ws = plan.windows(kind)
        for scen in (f"single {kind}", f"fleet {kind}"):
            xs, ys = [], []
            for w, pr in zip(ws, proof.windows.get(kind, [])):
                r = pr.closest.get(scen)
                if r is None or not math.isfinite(r.distance_m):
                    continue
                xs += [w.abort_from_s, w.abort_to_s]
                ys += [r.distance_m, r.distance_m]
            if xs:
                ax.plot(xs, ys, lw=1.2, color=_SCENARIO_COLOURS[scen], label=scen)
                top = max(top, float(np.percentile(ys, 90)))
    ax.axhline(plan.separation_m, color="#c4121a", ls="--", lw=1, label=f"required {plan.separation_m:g} m")
    _shade_phases(ax, show)
    ax.set_ylim(0, max(3 * plan.separation_m, 1.2 * top))
    ax.set_xlabel("abort instant, show time (s)")
    ax.set_ylabel("closest approach (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Contingency clearance: per window, the closest approach of any route (steps at the windows)")
    out.append(_img(fig))
    out.append("<table><tr><th>scenario</th><th>closest (m)</th><th>drone on its route</th><th>other drone</th>"
               "<th>t (s)</th><th>window</th><th>part of the route</th><th>result</th></tr>")
    for name, r in proof.closest.items():
        failed = [f for ws in proof.windows.values() for w in ws for f in w.failures if f.scenario == name]
        dist = f"{r.distance_m:.3f}" if math.isfinite(r.distance_m) else "none within reach"
        res = (f"<span class='fail'>{len(failed)} refuted</span>" if failed else "<span class='pass'>proven</span>")
        out.append(f"<tr><td>{_e(name)}</td><td>{dist}</td><td>{r.drone_a or '-'}</td><td>{r.drone_b or '-'}</td>"
                   f"<td>{r.t_s:.2f}</td><td>{r.window + 1}</td><td>{_e(r.where)}</td><td>{res}</td></tr>")
    out.append("</table>")
    lines = proof.failure_lines(plan, limit=20)
    if lines:
        out.append("<ul>" + "".join(f"<li class='fail'>{_e(x)}</li>" for x in lines) + "</ul>")
    risk = report.descent_risk
    out.append(f"<h3>Safety descending without GPS: residual risk</h3><p>A drone with no GPS at all brakes on its "
               f"IMU and descends where it is at {plan.descent_speed_mps:g} m/s; its position is assumed to drift "
               f"by up to {plan.descent_drift_mps:g} m/s. Abort instants checked every {plan.descent_resolution_s:g} s. "
               + (f"{len(risk)} stretch(es) where its column is not proven clear of the others:</p>" if risk else
                  "Every column is proven clear.</p>"))
    if risk:
        out.append("<table><tr><th>drone</th><th>abort instants (s)</th><th>closest drone</th>"
                   "<th>margin (m)</th></tr>")
        for r in risk[:200]:
            out.append(f"<tr><td>{r.drone}</td><td>{r.from_s:.1f} - {r.to_s:.1f}</td><td>{r.other}</td>"
                       f"<td>{r.closest_m:.2f}</td></tr>")
        out.append("</table>" + (f"<p>... and {len(risk) - 200} more.</p>" if len(risk) > 200 else ""))
    return out


def _e(text: str) -> str:
    return html.escape(str(text))


def _img(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return f"<img alt='plot' src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"


def _box(ax, box, a, b, color, name) -> None:
    half = [box[0] / 2, box[1] / 2]
    lo = [-half[0], -half[1], 0.0]
    hi = [half[0], half[1], box[2]]
    xs = [lo[a], hi[a], hi[a], lo[a], lo[a]]
    ys = [lo[b], lo[b], hi[b], hi[b], lo[b]]
    ax.plot(xs, ys, color=color, lw=1, ls="--", label=name)


def _shade_phases(ax, show: Show) -> None:
    seg = show.segments
    ax.axvspan(0, seg.takeoff_end_s, color="#eee")
    ax.axvspan(seg.landing_start_s, seg.end_s, color="#eee")
    for f in show.formations:
        ax.axvspan(f.at_s, f.at_s + f.hold_s, color="#e8f0fb")
