"""The plan's vectorised and cached computations give what the straightforward ones give, bit for bit.

Each test keeps the straightforward version (one piece, one drone, one duration at a time) as a
reference and compares on random inputs.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from choreography.contingency import clearance, routes
from choreography.contingency.routes import Departure, RouteOptions, ShapeError
from choreography.showfile.plan import cut_pieces, eval_pieces
from choreography.source import VehicleLimits

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)


def _reference_cut_pieces(breaks, coeffs, t0, t1):
    inner = breaks[(breaks > t0 + 1e-12) & (breaks < t1 - 1e-12)]
    b = np.concatenate([[t0], inner, [t1]])
    out = []
    for k in range(len(b) - 1):
        mid = 0.5 * (b[k] + b[k + 1])
        p = int(np.clip(np.searchsorted(breaks, mid, side="right") - 1, 0, len(breaks) - 2))
        shift = float(np.clip(b[k], breaks[p], breaks[p + 1]) - breaks[p])
        if b[k] < breaks[0] or b[k] > breaks[-1]:
            held = np.zeros_like(coeffs[:, 0])
            held[-1] = eval_pieces(breaks, coeffs, b[k], 0)
            out.append(held)
            continue
        asc = coeffs[::-1, p]
        new = np.zeros_like(asc)
        for m in range(asc.shape[0]):
            for j in range(m + 1):
                new[j] += asc[m] * math.comb(m, j) * shift ** (m - j)
        out.append(new[::-1])
    return b, np.stack(out, axis=1)


@given(st.integers(0, 10_000), st.integers(1, 9), st.integers(1, 5), st.booleans())
@settings(max_examples=80, deadline=None)
def test_cut_pieces_matches_the_piece_by_piece_shift(seed, n_pieces, n_paths, outside):
    rng = np.random.default_rng(seed)
    breaks = np.cumsum(np.concatenate([[rng.uniform(-5, 5)], rng.uniform(0.05, 3.0, n_pieces)]))
    coeffs = rng.normal(size=(6, n_pieces, n_paths, 3))
    span = breaks[-1] - breaks[0]
    lo, hi = (breaks[0] - 0.3 * span, breaks[-1] + 0.3 * span) if outside else (breaks[0], breaks[-1])
    t0, t1 = np.sort(rng.uniform(lo, hi, 2))
    if rng.random() < 0.3:                                           # a span starting on a break
        t0 = float(breaks[rng.integers(0, n_pieces)])
        t1 = max(t1, t0 + 0.1)
    b_ref, c_ref = _reference_cut_pieces(breaks, coeffs, float(t0), float(t1))
    b, c = cut_pieces(breaks, coeffs, float(t0), float(t1))
    assert np.array_equal(b, b_ref)
    assert c.shape == c_ref.shape and np.array_equal(c, c_ref)


def _reference_shift_matrices(tau0, h, n_coef):
    m = np.arange(n_coef)
    j = m[:, None]
    binom = clearance._binomials(n_coef)
    e = m[None, :] - j
    with np.errstate(invalid="ignore"):
        pow_t = np.where(e >= 0, tau0[:, None, None] ** np.maximum(e, 0), 0.0)
    pow_h = h[:, None, None] ** j[None]
    return np.where(e >= 0, binom.T[None] * pow_t * pow_h, 0.0)


@given(st.integers(0, 10_000), st.integers(1, 7))
@settings(max_examples=60, deadline=None)
def test_shift_matrices_match_one_power_per_entry(seed, n_coef):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 50))
    tau0 = rng.uniform(-3, 3, k) * rng.choice([1e-7, 1.0, 50.0], k)
    h = rng.uniform(0, 4, k)
    tau0[rng.random(k) < 0.2] = 0.0
    h[rng.random(k) < 0.2] = 0.0
    assert np.array_equal(clearance._shift_matrices(tau0, h, n_coef), _reference_shift_matrices(tau0, h, n_coef))


def _reference_box_candidates_dense(c_a, w_a, c_b, w_b, air_a, air_b, radius, grow, self_check, exclude_same):
    n_k, n_a = air_a.shape
    n_b = air_b.shape[1]
    allowed = np.ones((n_a, n_b), dtype=bool)
    if self_check:
        allowed = np.triu(allowed, 1)
    elif exclude_same:
        np.fill_diagonal(allowed, False)
    gap = np.maximum(0.0, np.abs(c_a[:, :, None] - c_b[:, None, :]) - w_a[:, :, None] - w_b[:, None, :])
    near = np.einsum("kabx,kabx->kab", gap, gap) < (radius + grow[:, :, None]) ** 2
    near &= air_a[:, :, None] & air_b[:, None, :] & allowed[None]
    return np.nonzero(near)


@given(st.integers(0, 10_000), st.sampled_from(["self", "cross", "cross-same"]))
@settings(max_examples=60, deadline=None)
def test_dense_broad_phase_matches_the_all_axes_test(seed, mode):
    rng = np.random.default_rng(seed)
    k, n_a = int(rng.integers(1, 30)), int(rng.integers(1, 20))
    n_b = n_a if mode != "cross" else int(rng.integers(1, 20))
    c_a, c_b = rng.uniform(-6, 6, (k, n_a, 3)), rng.uniform(-6, 6, (k, n_b, 3))
    w_a, w_b = rng.uniform(0, 1.5, (k, n_a, 3)), rng.uniform(0, 1.5, (k, n_b, 3))
    if mode == "self":
        c_b, w_b = c_a, w_a
    air_a, air_b = rng.random((k, n_a)) < 0.9, rng.random((k, n_b)) < 0.9
    grow = rng.uniform(0, 0.5, (k, n_a)) * (rng.random() < 0.5)
    args = (c_a, w_a, c_b, w_b, air_a, air_b, 1.5, grow, mode == "self", mode == "cross-same")
    got = clearance._box_candidates_dense(*args)
    ref = _reference_box_candidates_dense(*args)
    assert all(np.array_equal(g, r) for g, r in zip(got, ref))


def _reference_ground_slots(x, u, base, opt):
    """`routes._ground_slots` one drone at a time: candidates, zone, columns and steps per drone."""
    n = len(x)
    sep = opt.separation_m
    gap = opt.ground_factor * sep
    clear = opt.clear_m
    half = np.asarray(opt.zone_m[:2]) / 2 - 0.5 * sep
    compass = np.array([[math.cos(a), math.sin(a)] for a in np.arange(8) * math.pi / 4])
    tree_x = cKDTree(x[:, :2]) if n > 256 else None
    tree_3 = cKDTree(x) if n > 256 else None
    taken = np.zeros((n, 2))
    n_taken = 0
    out = np.zeros((n, 3))
    for v in np.lexsort((np.arange(n), x[:, 2])):
        own = bool(np.any(u[v, :2]))
        chosen = None
        fallback = None
        for levels in (np.arange(0, 6), np.arange(6, routes._SLOT_LEVELS)):
            if own:
                d_own = np.concatenate([base[v] + levels * gap, base[v] + levels * gap])
                u_own = np.concatenate([np.tile(u[v, :2], (len(levels), 1)), np.tile(-u[v, :2], (len(levels), 1))])
            elif levels[0] == 0:
                d_own, u_own = np.array([base[v]]), np.zeros((1, 2))
            else:
                d_own, u_own = np.zeros(0), np.zeros((0, 2))
            d_cmp = np.repeat(max(base[v], gap) + levels * gap, 8)
            u_cmp = np.tile(compass, (len(levels), 1))
            dist = np.concatenate([d_own, d_cmp])
            dirs = np.concatenate([u_own, u_cmp])
            cost = dist + np.concatenate([np.zeros(len(d_own)), np.full(len(d_cmp), 0.5 * gap)])
            g = x[v, :2] + dirs * dist[:, None]
            ok = np.all(np.abs(g) <= half, axis=1)
            if n_taken:
                ok &= np.linalg.norm(g[:, None] - taken[None, :n_taken], axis=-1).min(axis=1) >= gap
            if not ok.any():
                continue
            cand = np.nonzero(ok)[0]
            cand = cand[np.argsort(cost[cand], kind="stable")]
            if fallback is None:
                fallback = (g[cand[0]], dirs[cand[0]] * dist[cand[0]])
            good = (routes._column_clear(x, v, g[cand], clear, tree_x)
                    & ~routes._crosses_many(x, v, g[cand], dist[cand], clear, tree_3))
            if good.any():
                c = cand[np.argmax(good)]
                chosen = (g[c], dirs[c] * dist[c])
                break
        if chosen is None:
            if fallback is None:
                raise ShapeError(f"drone {v + 1} finds no ground slot inside the zone", int(v))
            chosen = fallback
        out[v, :2] = chosen[1]
        taken[n_taken] = chosen[0]
        n_taken += 1
    return out


def _slot_case(seed, n):
    rng = np.random.default_rng(seed)
    opt = RouteOptions(float(rng.uniform(1.0, 3.0)), 2.0,
                       (float(rng.uniform(15, 80)), float(rng.uniform(15, 80)), 50.0), LIM)
    x = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(2, 20, n)])
    if rng.random() < 0.3:
        x[:, 1] = 0.0                                                # a wall
    u = np.zeros((n, 3))
    kind = int(rng.integers(0, 3))
    if kind == 1:
        u[:, 1] = 1.0
    elif kind == 2:
        u[:, :2] = rng.normal(size=(n, 2))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        u[rng.random(n) < 0.3] = 0.0                                 # some without a direction
    base = rng.uniform(0, 6, n) * (kind != 0)
    return x, u, base, opt


def _both(x, u, base, opt):
    out = []
    for f in (routes._ground_slots, _reference_ground_slots):
        try:
            out.append(f(x, u, base, opt))
        except ShapeError as exc:
            out.append(str(exc))
    return out


@given(st.integers(0, 10_000), st.integers(1, 40))
@settings(max_examples=60, deadline=None)
def test_ground_slots_match_the_drone_by_drone_search(seed, n):
    got, ref = _both(*_slot_case(seed, n))
    assert type(got) is type(ref)
    assert got == ref if isinstance(ref, str) else np.array_equal(got, ref)


def test_ground_slots_of_a_large_fleet_match_the_drone_by_drone_search():
    # Above 256 drones the columns and steps are looked up with k-d trees, one drone at a time.
    x, u, base, opt = _slot_case(7, 300)
    opt = RouteOptions(opt.separation_m, 2.0, (200.0, 200.0, 50.0), LIM)
    x[:, :2] *= 4.0
    got, ref = _both(x, u, base, opt)
    assert np.array_equal(got, ref)


def _reference_glides_ok(dep, offsets, durations_s, limits, margin):
    u = np.linspace(0.0, 1.0, 41)
    T = np.asarray(durations_s, dtype=float)[:, None]
    h1 = (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / T
    h2 = (60 * u - 180 * u ** 2 + 120 * u ** 3) / T ** 2
    h3 = (60 - 360 * u + 360 * u ** 2) / T ** 3
    m, n_s = h1.shape
    _p, v_s, a_s, j_s = (x.reshape(m, n_s, *x.shape[1:]) for x in dep.at((dep.t_s + u * T).ravel()))
    v = v_s + h1[..., None, None] * offsets
    a = a_s + h2[..., None, None] * offsets
    j = j_s + h3[..., None, None] * offsets
    w = routes._within
    return (w(np.hypot(v[..., 0], v[..., 1]), np.hypot(v_s[..., 0], v_s[..., 1]), limits.max_speed_xy, margin)
            & w(v[..., 2], v_s[..., 2], limits.max_speed_up, margin)
            & w(-v[..., 2], -v_s[..., 2], limits.max_speed_down, margin)
            & w(np.linalg.norm(a, axis=-1), np.linalg.norm(a_s, axis=-1), limits.max_accel, margin)
            & w(np.linalg.norm(j, axis=-1), np.linalg.norm(j_s, axis=-1), limits.max_jerk, margin))


@given(st.integers(0, 10_000))
@settings(max_examples=30, deadline=None)
def test_glide_checks_with_the_departures_memo_match_fresh_ones(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 6))
    c = rng.normal(size=(6, n, 3)) * np.array([0.002, 0.02, 0.1, 0.3, 1.0, 5.0])[:, None, None]

    def states(ts):
        ts = np.asarray(ts, dtype=float)[:, None, None]
        out = []
        for der in range(4):
            val = np.zeros((len(ts), n, 3))
            for m in range(6 - der):
                power = 5 - m
                val = val * ts + c[m] * (math.factorial(power) / math.factorial(power - der))
            out.append(val)
        return tuple(out)

    t_s = float(rng.uniform(0, 5))
    p, v, a, _ = (x[0] for x in states([t_s]))
    dep = Departure(t_s, p, v, a, lambda t: tuple(x[0] for x in states([t])), states)
    fresh = Departure(t_s, p, v, a, lambda t: tuple(x[0] for x in states([t])), states)
    for _ in range(12):                                              # the memo fills up, is reused, is cleared
        off = rng.normal(size=(n, 3)) * rng.uniform(0.1, 4.0)
        durations = np.round(rng.uniform(0.25, 20.0, int(rng.integers(1, 12))) * 4) / 4
        got = routes._glides_ok(dep, off, durations, LIM, 0.97)
        assert np.array_equal(got, _reference_glides_ok(fresh, off, durations, LIM, 0.97))


_SMALL: list = []


def _small_show():
    """A small compiled show with its plan (compiled once for the module)."""
    if not _SMALL:
        import tempfile
        from pathlib import Path

        from choreography.compile import compile_show
        from choreography.source import parse_show
        from tests.conftest import SIMPLE_FORMATIONS, show_text

        path = Path(tempfile.mkdtemp()) / "s.toml"
        path.write_text(show_text(SIMPLE_FORMATIONS))
        _SMALL.append(compile_show(parse_show(path)))
    return _SMALL[0]


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_memoised_fleet_pieces_match_the_pieces_of_each_group(seed):
    # prove_fleet's groups take their pieces from every drone's, computed once per departure (and show
    # span) on the Nominal: the same as computing the group's own.
    import dataclasses

    from choreography.contingency.proof import Nominal, composite_pieces
    from choreography.showfile.plan import shape_pieces

    show = _small_show()
    plan = show.contingency
    rng = np.random.default_rng(seed)
    nominal = Nominal(show)
    n = show.n_drones
    for _ in range(4):                                               # the memo is filled and then reused
        dep = plan.departures[int(rng.integers(0, len(plan.departures)))]
        shape = plan.shapes[dep.shape]
        drones = np.sort(rng.choice(n, int(rng.integers(1, n + 1)), replace=False))
        t0 = float(dep.depart_s - rng.choice([0.0, rng.uniform(0.0, 20.0)]))
        got_b, got_c = composite_pieces(nominal, drones, t0, dep.depart_s, shape)
        sub = dataclasses.replace(shape, waypoints=shape.waypoints[drones], offsets=shape.offsets[drones])
        show_c = nominal.coeffs[:, :, drones]
        rb, rc = shape_pieces(sub, dep.depart_s, nominal.breaks, show_c)
        if dep.depart_s > t0 + 1e-9:
            nb, nc = cut_pieces(nominal.breaks, show_c, t0, dep.depart_s)
            rb, rc = np.concatenate([nb[:-1], rb]), np.concatenate([nc, rc], axis=1)
        assert np.array_equal(got_b, rb) and np.array_equal(got_c, rc)


def _reference_assign_layers_once(w0, x, pads, opt, bias, step_m, side, floor_m, *, lowest, clear):
    """`routes._assign_layers_once` choosing each drone's layer as the minimum of a key per free layer."""
    n = len(w0)
    sep = opt.separation_m
    step = step_m if step_m is not None else opt.layer_factor * sep
    z_lo = opt.min_altitude_m + sep if floor_m is None else max(opt.min_altitude_m + sep, floor_m)
    z_hi = opt.zone_m[2] - 0.5 * sep
    if z_hi < z_lo:
        raise ShapeError(f"no room for altitude layers between {z_lo:.1f} m and {z_hi:.1f} m", 0)
    layers = z_lo + step * np.arange(int((z_hi - z_lo) // step) + 1)
    n_layers = len(layers)
    over = np.hypot(*(w0[:, :2] - pads[:, :2]).T) < 0.05
    out = np.where(over, w0[:, 2], np.nan)
    moving = np.nonzero(~over)[0]
    if not len(moving):
        return out
    feasible = routes._vertical_intervals(w0, x, clear)
    feasible[side < 0, 1] = np.minimum(feasible[side < 0, 1], w0[side < 0, 2])
    feasible[side > 0, 0] = np.maximum(feasible[side > 0, 0], w0[side > 0, 2])
    # Conflicts of the horizontal legs (synchronised lines, flat): drones that may not share a layer.
    flat0 = w0.copy()
    flat0[:, 2] = 0.0
    flatd = np.column_stack([pads[:, :2] - w0[:, :2], np.zeros(n)])
    flatd[over] = 0.0
    edges = routes._line_conflicts(flat0, flatd, clear)
    adj: list[set[int]] = [set() for _ in range(n)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    # Columns: drones within `clear` horizontally keep their vertical order.
    tree = cKDTree(w0[:, :2])
    below: list[list[int]] = [[] for _ in range(n)]
    for a, b in tree.query_pairs(clear, output_type="ndarray"):
        lo, hi = (a, b) if w0[a, 2] <= w0[b, 2] else (b, a)
        below[hi].append(lo)
    crowded = routes._static_layer_blocks(w0, pads, x, layers, clear, over)          # (N, L) soft
    level = np.full(n, -1)
    bias = np.zeros(n, dtype=int) if bias is None else bias
    for v in moving[np.lexsort((moving, w0[moving, 2]))]:
        floor = max((level[u] + 1 for u in below[v] if level[u] >= 0), default=0)
        # An over-pad drone below in the same column holds its altitude: stay above it.
        for u in below[v]:
            if over[u]:
                floor = max(floor, int(np.searchsorted(layers, out[u] + step - 1e-9)))
        lo_z, hi_z = feasible[v]
        used = {level[u] for u in adj[v] if level[u] >= 0}
        blocked = routes._blocked_by_fixed(v, w0, pads, over, out, layers, clear)
        free = [k for k in range(max(floor, 0), n_layers) if k not in used and k not in blocked]
        if not free:
            raise ShapeError(f"drone {v + 1} finds no free altitude layer (of {n_layers}, {step:.2f} m apart)", v)
        target = w0[v, 2] + bias[v] * step
        # A layer the drone's vertical line reaches clear of the formation first; then the nearest to
        # its altitude (or, packing, the lowest).
        level[v] = min(free, key=lambda k: (not lo_z <= layers[k] <= hi_z, bool(crowded[v, k]),
                                            k if lowest else abs(layers[k] - target), k))
    out[moving] = layers[level[moving]]
    return out


@given(st.integers(0, 10_000), st.booleans())
@settings(max_examples=40, deadline=None)
def test_layer_choice_matches_the_layer_by_layer_minimum(seed, lowest):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    opt = RouteOptions(float(rng.uniform(1.0, 3.0)), 2.0, (80.0, 80.0, float(rng.uniform(25, 60))), LIM)
    x = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-3, 3, n), rng.uniform(5, 20, n)])
    w0 = x + np.array([0.0, -float(rng.uniform(0, 6)), 0.0])
    pads = np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-30, -20, n), np.zeros(n)])
    over = rng.random(n) < 0.15                                      # some already over their pads
    w0[over, :2] = pads[over, :2]
    bias = rng.integers(-2, 3, n) * (rng.random() < 0.5)
    side = rng.choice([-1.0, 0.0, 1.0], n) * (rng.random() < 0.3)
    step = None if rng.random() < 0.5 else 1.05 * opt.separation_m
    floor = None if rng.random() < 0.7 else float(rng.uniform(5, 15))
    clear = opt.clear_m if rng.random() < 0.5 else 1.05 * opt.separation_m
    out = []
    for f in (routes._assign_layers_once, _reference_assign_layers_once):
        try:
            out.append(f(w0, x, pads, opt, bias, step, side, floor, lowest=lowest, clear=clear))
        except ShapeError as exc:
            out.append(str(exc))
    got, ref = out
    assert type(got) is type(ref)
    assert got == ref if isinstance(ref, str) else np.array_equal(got, ref, equal_nan=True)
