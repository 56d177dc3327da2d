"""One UAV's NMPC (the NMPC paper's section 4): classical tracking and the three avoidance strategies.

The optimal control problem, for UAV i at step k (paper, "0. Classical NMPC"):

    min_u  J_i = sum_{n=1}^{N_p} ||y_{k+n} - y_ref_{k+n}||^2_Q + ||u_{k+n-1} - u_{k+n-2}||^2_R
    s.t.   x_{k+n} = F(x_{k+n-1}, u_{k+n-1}),  u in U  (thrust range, tilt limit),  z >= floor

and, for a UAV that gives way (lower passing priority), one of:

1. ``constraint``: ||d_ij,k+n||_2 >= d_s for every neighbour j and n = 1..N_p (written squared, smooth;
   d_s plus a sampling margin, `NmpcParams.constraint_margin_m`);
2. ``cost``: J_i - sum_n sum_j A_ij ||d_ij,k+n||^2_G with A_ij = 1 / (1 + exp(gamma D)),
   D = d_ij - d_min, d_min = d_s (1 + S). A_ij carries no prediction index in the paper: it is
   computed once per solve from the distance between the UAVs now, a gain that switches the
   repulsion on near d_min (`NmpcParams.avoidance_weight` = "predicted" evaluates it on every
   predicted distance instead, which turns -A(d) ||d||^2 into a well that also attracts);
3. ``corridor``: |p - p_ref| <= beta on every axis (simple bounds on the predicted positions).

d_ij,k+n = p_i,k+n - p_j,k+n uses UAV j's trajectory predicted at the previous step (the paper's
full information exchange, one step late: each UAV solves at the same instant as the others).

Transcription: multiple shooting (states and inputs both decision variables, interleaved
stage by stage), one `nlpsol` built per strategy and neighbour count and reused for every
step; each solve is warm-started from the previous solution shifted by one step (primal and
multipliers). IPOPT (exact Hessian, MUMPS) stands in for the paper's fmincon.

`soft=True` turns the constraint strategy's ||d|| >= d_s into an exact L1 penalty on a slack
(Kerrigan & Maciejowski, 2000): the same answer whenever the hard problem is feasible, and an
answer (the least violation) when a disturbance has already pushed the UAVs inside d_s, where the
hard problem has none. The show's fleet uses it; the paper's study keeps the hard constraint.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import G, VehicleParams
from .model import N_INPUTS, N_STATES, NmpcParams, discrete_dynamics, input_bounds

_BUILD_LOCK = threading.Lock()
"""CasADi's solver construction (`nlpsol`: plugin loading and code setup) is not thread-safe: two threads
building at once abort the process, as in a Dask worker running several threads. Solving is per instance."""


STRATEGIES = ("classical", "constraint", "cost", "corridor")
"""classical: tracking only (the UAV with the right of way); then the paper's three strategies."""
AVOIDING = STRATEGIES[1:]
FAR_M = 1.0e3
"""Where an unused neighbour slot is put (its constraint is also switched off; zero collision weight)."""
_STAGE = N_STATES + N_INPUTS


@dataclass(frozen=True)
class Plan:
    """The result of one NMPC step."""

    u: np.ndarray
    """(3,) input to apply now: [T m/s^2, phi_ref rad, theta_ref rad]."""
    x: np.ndarray
    """(N+1, 8) predicted states, x[0] the current one; the trajectory the other UAVs receive."""
    inputs: np.ndarray
    """(N, 3) predicted inputs."""
    success: bool
    """The solver converged (False: `u` and `x` are the previous plan shifted, or hover)."""
    status: str
    """The solver's return status."""
    iterations: int
    cpu_s: float
    """Process CPU time of this step (the solve and its set-up), s."""
    violation: float
    """Largest slack of the soft constraint, m^2 (0 for hard constraints)."""


def avoidance_weight(distance, params: NmpcParams):
    """The cost strategy's A_ij = 1 / (1 + exp(gamma (d - d_min))), as 0.5 (1 - tanh(gamma (d - d_min) / 2)).

    The two are the same function; the tanh form does not overflow for far neighbours.

    Args:
        distance: d_ij, m: a float, an array or a CasADi expression.
        params: gamma and d_min = d_s (1 + S).

    Returns:
        A_ij in [0, 1], of distance's kind.
    """
    big_d = (distance - params.d_min_m) * (params.gamma_per_m / 2)
    tanh = ca.tanh if isinstance(distance, (ca.SX, ca.MX)) else np.tanh
    return 0.5 * (1 - tanh(big_d))


class Nmpc:
    """The NMPC of one UAV: a solver built once, warm-started step after step.

    Args:
        strategy: one of `STRATEGIES`.
        vehicle: the prediction model's parameters (nominal thrust efficiency).
        params: horizon, sampling time, weights, limits.
        n_neighbours: neighbour slots (UAVs this one gives way to); unused slots are put far away.
        soft: the constraint strategy as an exact penalty (see the module docstring).
        solver: "ipopt" (the paper's reproduction) or "sqpmethod" (SQP with CasADi's qrqp).
        penalty: the exact penalty's weight per m^2 of violation per step. It must exceed the hard
            constraint's multiplier (about 2 per step where the study's constraint binds); much more
            makes IPOPT fail to converge from inside d_s (1e3 did not within 200 iterations).

    Raises:
        ValueError: an unknown strategy or solver, or neighbour slots for the classical NMPC.
    """

    def __init__(self, strategy: str, vehicle: VehicleParams, params: NmpcParams, n_neighbours: int = 1,
                 *, soft: bool = False, solver: str = "ipopt", penalty: float = 100.0):
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
        if solver not in ("ipopt", "sqpmethod"):
            raise ValueError(f"solver {solver!r}: expected ipopt or sqpmethod")
        if strategy == "classical":
            n_neighbours = 0
        self.strategy = strategy
        self.params = params
        self.vehicle = vehicle
        self.n_neighbours = n_neighbours
        self.soft = soft and strategy == "constraint" and n_neighbours > 0
        self.horizon = params.horizon
        self._build(solver, penalty)
        self.reset()

    # ------------------------------------------------------------------ construction

    def _build(self, solver: str, penalty: float) -> None:
        p, n, m = self.params, self.params.horizon, self.n_neighbours
        F = discrete_dynamics(self.vehicle, p)
        xs = [ca.SX.sym(f"x{k}", N_STATES) for k in range(n + 1)]
        us = [ca.SX.sym(f"u{k}", N_INPUTS) for k in range(n)]
        slacks = [ca.SX.sym(f"s{k}", m) for k in range(n)] if self.soft else []
        # Parameters: previous input, disturbance and thrust efficiency of the model, the reference
        # y_ref (N, 6) and the neighbours' predicted positions (m, N, 3), flattened.
        u_prev = ca.SX.sym("u_prev", N_INPUTS)
        dist = ca.SX.sym("W", 3)
        alpha = ca.SX.sym("alpha")
        y_ref = ca.SX.sym("y_ref", 6, n)
        others = [ca.SX.sym(f"q{j}", 3, n) for j in range(m)]
        weights = ca.SX.sym("A", m)         # A_ij from the current distances (cost strategy, "current")
        active = ca.SX.sym("on", m)         # 1 for a neighbour in the slot, 0 for an empty slot
        q = ca.diag(ca.vertcat(*([p.q_position] * 3 + [p.q_velocity] * 3)))
        r = ca.diag(ca.vertcat(p.r_thrust, p.r_attitude, p.r_attitude))
        cost = 0
        g, lbg, ubg = [], [], []
        d2s = (p.safety_distance_m + p.constraint_margin_m) ** 2
        for k in range(n):
            g.append(xs[k + 1] - F(xs[k], us[k], dist, alpha))       # the shooting gaps, closed at the optimum
            lbg += [0.0] * N_STATES
            ubg += [0.0] * N_STATES
            e = xs[k + 1][0:6] - y_ref[:, k]
            du = us[k] - (u_prev if k == 0 else us[k - 1])
            cost += ca.mtimes([e.T, q, e]) + ca.mtimes([du.T, r, du])
            for j in range(m):
                d = xs[k + 1][0:3] - others[j][:, k]
                dd = ca.dot(d, d)
                if self.strategy == "constraint":
                    # on_j (||d||^2 - d_s^2) >= 0: an empty slot (on_j = 0) constrains nothing.
                    g.append(active[j] * (dd - d2s) + (slacks[k][j] if self.soft else 0))
                    lbg.append(0.0)
                    ubg.append(ca.inf)
                elif self.strategy == "cost":
                    if p.avoidance_weight == "predicted":
                        a = avoidance_weight(ca.sqrt(dd + 1e-9), p)
                    else:
                        a = weights[j]
                    cost -= a * p.collision_weight * dd
            if self.soft:
                cost += penalty * ca.sum1(slacks[k])
        blocks = []
        for k in range(n):
            blocks += [xs[k], us[k]]
        blocks.append(xs[n])
        w = ca.vertcat(*blocks, *slacks)
        par = ca.vertcat(u_prev, dist, alpha, ca.vec(y_ref), *[ca.vec(o) for o in others], weights, active)
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": par}
        if solver == "ipopt":
            opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                    "ipopt.max_iter": p.max_iter, "ipopt.tol": p.tol, "ipopt.acceptable_tol": 1e-3,
                    "ipopt.acceptable_iter": 3, "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                    "ipopt.mu_init": 1e-3, "ipopt.bound_relax_factor": 0.0, "ipopt.mu_strategy": p.mu_strategy}
        else:
            opts = {"print_time": False, "print_header": False, "print_iteration": False, "print_status": False,
                    "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False,
                                                       "print_info": False, "error_on_fail": False},
                    "max_iter": p.max_iter, "tol_pr": 1e-6, "tol_du": 1e-4, "error_on_fail": False,
                    "hessian_approximation": "exact", "convexify_strategy": "regularize"}
        with _BUILD_LOCK:
            self._solver = ca.nlpsol(f"nmpc_{self.strategy}", solver, nlp, opts)
        self._solver_name = solver
        self.n_w = int(w.shape[0])
        self.n_g = int(sum(int(gi.shape[0]) for gi in g))
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        # Bounds: inputs in U, heights above the floor, slacks >= 0; x_0 is fixed per solve.
        ulo, uhi = input_bounds(p)
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        for k in range(n):
            lbx[k * _STAGE + N_STATES:(k + 1) * _STAGE] = ulo
            ubx[k * _STAGE + N_STATES:(k + 1) * _STAGE] = uhi
        for k in range(1, n + 1):
            lbx[k * _STAGE + 2] = p.floor_m
        n_main = n * _STAGE + N_STATES
        lbx[n_main:] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._n_main = n_main

    # ------------------------------------------------------------------ warm start

    def reset(self) -> None:
        """Forget the previous solution (the next solve starts cold, from hover at the current state)."""
        self._w: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self.last: Plan | None = None

    def _initial_guess(self, x0: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        n = self.horizon
        if self._w is None:
            w = np.zeros(self.n_w)
            hover = np.array([G / alpha, 0.0, 0.0])
            for k in range(n):
                w[k * _STAGE:k * _STAGE + N_STATES] = x0
                w[k * _STAGE + N_STATES:(k + 1) * _STAGE] = hover
            w[n * _STAGE:n * _STAGE + N_STATES] = x0
            return w, None, None
        # Primal and bound multipliers: x_1..x_N, u_1..u_{N-1} (and the slacks) move one stage earlier,
        # the last ones repeat; x_0 is the measured state.
        w = self._shift(self._w)
        w[0:N_STATES] = x0
        lam_x = self._shift(self._lam_x)
        lam_x[0:N_STATES] = 0.0
        # Multipliers of g, grouped per stage (the gap then the neighbour rows): shift one stage.
        per = self.n_g // n
        lg = self._lam_g.reshape(n, per)
        lam_g = np.vstack([lg[1:], lg[-1:]]).ravel()
        return w, lam_x, lam_g

    def _shift(self, v: np.ndarray) -> np.ndarray:
        """A vector laid out like the decision variables, one stage earlier (its last stage repeated)."""
        n = self.horizon
        out = v.copy()
        out[:(n - 1) * _STAGE] = v[_STAGE:n * _STAGE]
        out[(n - 1) * _STAGE:(n - 1) * _STAGE + N_STATES] = v[n * _STAGE:n * _STAGE + N_STATES]
        if self.soft:
            s = v[self._n_main:].reshape(n, self.n_neighbours)
            out[self._n_main:] = np.vstack([s[1:], s[-1:]]).ravel()
        return out

    # ------------------------------------------------------------------ one step

    def solve(self, x0: np.ndarray, u_prev: np.ndarray, y_ref: np.ndarray, neighbours: np.ndarray | None = None,
              *, neighbours_now: np.ndarray | None = None, disturbance: np.ndarray | None = None,
              alpha: float = 1.0) -> Plan:
        """One NMPC step: the optimal plan from the current state.

        Args:
            x0: (8,) current state [p m, v m/s, phi rad, theta rad], show frame.
            u_prev: (3,) the input applied over the last interval (for the rate cost).
            y_ref: (N, 6) reference [p, v] at t + dt .. t + N dt, show frame.
            neighbours: (M, N, 3) positions of the UAVs this one gives way to at the same instants
                (their previous-step plans, shifted), M <= the neighbour slots; None or M = 0: none.
            neighbours_now: (M, 3) their positions now, for the cost strategy's A_ij (default: the first
                predicted positions).
            disturbance: (3,) W of the model, m/s^2 (default zero).
            alpha: the model's thrust efficiency.

        Returns:
            The plan; on a solver failure the previous plan shifted by one step (or hover) with
            success False.
        """
        cpu0 = time.process_time()
        n, p = self.horizon, self.params
        x0 = np.asarray(x0, dtype=float)
        y_ref = np.asarray(y_ref, dtype=float)
        if y_ref.shape != (n, 6):
            raise ValueError(f"y_ref must have shape ({n}, 6); got {y_ref.shape}")
        slots = np.full((self.n_neighbours, n, 3), FAR_M)
        if neighbours is not None and len(neighbours) and self.n_neighbours:
            nb = np.asarray(neighbours, dtype=float)
            if nb.shape[1:] != (n, 3) or len(nb) > self.n_neighbours:
                raise ValueError(f"neighbours must have shape (<= {self.n_neighbours}, {n}, 3); got {nb.shape}")
            slots[:len(nb)] = nb
        a_w = np.zeros(self.n_neighbours)
        on = np.zeros(self.n_neighbours)
        if neighbours is not None and len(neighbours):
            on[:len(neighbours)] = 1.0
        if self.strategy == "cost" and neighbours is not None and len(neighbours):
            now = np.asarray(neighbours_now if neighbours_now is not None else slots[:len(neighbours), 0])
            a_w[:len(now)] = avoidance_weight(np.linalg.norm(now - x0[0:3], axis=1), p)
        par = np.concatenate([np.asarray(u_prev, dtype=float), np.zeros(3) if disturbance is None else disturbance,
                              [alpha], y_ref.ravel(), *[s.ravel() for s in slots], a_w, on])
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[0:N_STATES] = ubx[0:N_STATES] = x0
        if self.strategy == "corridor":
            for k in range(1, n + 1):
                i = k * _STAGE
                lbx[i:i + 3] = y_ref[k - 1, 0:3] - p.corridor_m
                ubx[i:i + 3] = y_ref[k - 1, 0:3] + p.corridor_m
                lbx[i + 2] = max(lbx[i + 2], p.floor_m)
                ubx[i + 2] = max(ubx[i + 2], lbx[i + 2])
        w0, lam_x0, lam_g0 = self._initial_guess(x0, alpha)
        args = {"x0": w0, "p": par, "lbx": lbx, "ubx": ubx, "lbg": self._lbg, "ubg": self._ubg}
        if lam_x0 is not None:
            args["lam_x0"], args["lam_g0"] = lam_x0, lam_g0
        sol = self._solver(**args)
        stats = self._solver.stats()
        ok = bool(stats.get("success", False))
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(sol["x"]).ravel()
        if ok and np.all(np.isfinite(w)):
            self._w, self._lam_x, self._lam_g = w, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel()
            xs, us = self._unpack(w)
            viol = float(w[self._n_main:].max()) if self.soft else 0.0
            plan = Plan(us[0].copy(), xs, us, True, status, int(stats.get("iter_count", 0)), 0.0, viol)
        else:
            plan = self._fallback(x0, alpha, status, int(stats.get("iter_count", 0)))
        plan = Plan(plan.u, plan.x, plan.inputs, plan.success, plan.status, plan.iterations,
                    time.process_time() - cpu0, plan.violation)
        self.last = plan
        return plan

    def _unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.horizon
        stages = w[:n * _STAGE].reshape(n, _STAGE)
        xs = np.vstack([stages[:, :N_STATES], w[n * _STAGE:n * _STAGE + N_STATES]])
        return xs, stages[:, N_STATES:].copy()

    def _fallback(self, x0: np.ndarray, alpha: float, status: str, iterations: int) -> Plan:
        # The previous plan shifted by one step (its second input now), or hover when there is none;
        # the next solve starts cold, since a failed iterate is a poor warm start.
        if self.last is not None:
            us = np.vstack([self.last.inputs[1:], self.last.inputs[-1:]])
            xs = np.vstack([self.last.x[1:], self.last.x[-1:]])
            xs[0] = x0
        else:
            us = np.tile([G / alpha, 0.0, 0.0], (self.horizon, 1))
            xs = np.tile(x0, (self.horizon + 1, 1))
        self._w = self._lam_x = self._lam_g = None
        return Plan(us[0].copy(), xs, us, False, status, iterations, 0.0, 0.0)
