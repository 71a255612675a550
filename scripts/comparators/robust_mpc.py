r"""A robust linear MPC for car following: the comparator a control engineer would write.

One quadratic program per step, over the same exact linear model as rhsim
(``scenario.system()``: state ``x = (gap, v, vl)``, input ``a``, disturbance ``al``,
``x' = A x + B a + C al``), horizon ``H = scenario.horizon``:

.. math::

    \min_{a_0..a_{H-1}} \sum_{t=1}^{H} q_v (v_t - v_{target})^2
        + \sum_{t=0}^{H-1} r_a a_t^2 + r_j (a_t - a_{t-1})^2

subject to, for ``t = 1..H``,

- the input set ``a_min <= a_t <= a_max`` and the speed limits ``0 <= v_t <= v_max`` (the
  ego's own speed does not depend on the lead: no tightening);
- the **tightened gap constraint** ``gap_t^worst(a) >= d_safe``: the gap for the worst lead
  acceleration sequence in ``W`` (:func:`worst_gap_offsets`); with a band (``d_max > 0``)
  also ``gap_t^best(a) <= d_max`` for the lead that escapes fastest;
- the **braking terminal constraint** at ``t = H`` (:func:`braking_pieces`), with
  ``D = d_safe + terminal_margin`` and ``v_H <= v_cap`` (rhsim's terminal set, stated for
  the same braking maneuver):

  .. math::

     gap_H^{worst}(a) \ge D, \qquad gap_H^{worst}(a) + D_l(v_{l,H}^{worst}) - D_e(v_H) \ge D

  The ego, braking from step H, stops behind the lead that brakes hardest. ``D_l`` is the
  lead's exact stopping travel in the model, a number at each step; ``D_e`` the ego's, a
  convex piecewise-linear function of ``v_H`` written as the maximum of its pieces, so the
  condition is a set of linear constraints (exact, not linearized).

*Worst case of a linear predicate.* The gap at step ``t`` is ``gap_t = p_t + sum_s g_ts al_s``
with every gain ``g_ts > 0`` (``C``'s gap entry and the later travel of the lead's speed). Over
the box ``al_s in [lo, hi]`` its minimum is the closed form ``p_t + sum_s g_ts mid - sum_s
|g_ts| half`` (:func:`box_worst`), attained at ``al = lo``. The lead never reverses
(the assumption ``vl >= vl_min``, ``vl_min = 0`` when following): then the lead's set is the
box intersected with ``vl_s >= vl_min``, and the minimum is attained by the lead that brakes
hardest until it reaches ``vl_min`` (``al_s = max(al_min, (vl_min - vl_s)/T)``, the
adversaries' :func:`scenarios.adversaries.feasible_accel`): that sequence minimizes every
speed ``vl_s`` and the last speed at once, and the lead's travel ``T sum vl_s + cT (vl_t -
vl_0)`` is increasing in each. It agrees with the box closed form until the lead stops.
(proof: docs/design.md, section 'Robust MPC: the lead that brakes hardest is the worst case')

*Terminal constraint (claim).* Let the ego brake from step H with ``b' = min(-a_min,
-al_min)`` (its hardest braking, at most the lead's) and stop exactly (the final step's
input ``-v/T``). Against any lead behaviour allowed by the assumption the gap at every step
after H is at least ``min(gap_H^worst, gap_H^worst + D_l - D_e(v_H))``. proof: docs/design.md,
section 'Robust MPC: the braking terminal constraint'. So a plan meeting the constraints
leaves a safe continuation after the horizon (a backup, in the sense of Chisci et al.).

*Solver.* Clarabel, through cvxpy with the problem built once with parameters (DPP), so each
step only updates numbers: an interior-point method solves these small dense QPs to 1e-8
with no tuning, so the tightened constraints hold in the returned plan to far below a
millimetre; OSQP (ADMM) is as fast here but its default 1e-3/1e-4 accuracy would let the
plan cross a tightened bound by centimetres unless the tolerances are tightened, which costs
it its speed. If the QP is infeasible (or the solver fails) the controller brakes fully and
counts the step (``infeasible_steps``; the steps where full braking is the only feasible plan
are counted apart, ``braking_steps``).

Run it: ``rhsim run follow --controller scripts/comparators/robust_mpc.py:RobustMPC``.
"""

from __future__ import annotations

import math

import numpy as np

from scenarios.adversaries import V_MAX, feasible_accel

__all__ = ["RobustMPC", "box_worst", "braking_pieces", "extreme_lead", "prediction",
           "stop_travel", "worst_gap_offsets"]


def prediction(system, H: int):
    r"""Prediction matrices of ``x_t = Phi_t x_0 + Gu_t a + Gw_t al + d_t``, ``t = 1..H``.

    Returns ``Phi (H, n, n)``, ``Gu (H, n, H)``, ``Gw (H, n, H)``, ``d (H, n)`` (floats;
    row ``t - 1`` is step ``t``; ``a`` and ``al`` are the length-H sequences)."""
    A, B, C, c = (np.asarray(m, float) for m in (system.A, system.B, system.C, system.c))
    n = A.shape[0]
    Phi, Gu, Gw, d = (np.zeros((H, n, n)), np.zeros((H, n, H)), np.zeros((H, n, H)),
                      np.zeros((H, n)))
    P, Gu_t, Gw_t, d_t = np.eye(n), np.zeros((n, H)), np.zeros((n, H)), np.zeros(n)
    for t in range(H):
        P, Gu_t, Gw_t, d_t = A @ P, A @ Gu_t, A @ Gw_t, A @ d_t + c
        Gu_t[:, t] += B[:, 0]
        Gw_t[:, t] += C[:, 0]
        Phi[t], Gu[t], Gw[t], d[t] = P, Gu_t, Gw_t, d_t
    return Phi, Gu, Gw, d


def box_worst(gains, lo: float, hi: float) -> float:
    """``min over al in [lo, hi]^H of gains . al``: ``gains . mid - |gains| . half`` (closed
    form of a linear predicate's worst case under a box disturbance)."""
    g = np.asarray(gains, float)
    return float(g.sum() * (lo + hi) / 2 - np.abs(g).sum() * (hi - lo) / 2)


def extreme_lead(vl0: float, H: int, scenario, *, brake: bool) -> np.ndarray:
    """The lead's accelerations (H,) that brake hardest (``brake``) or accelerate hardest,
    kept in the lead's speed range as the adversaries keep it (``feasible_accel``)."""
    lo, hi, T = scenario.al_min, scenario.al_max, scenario.period
    v_hi = min(scenario.vl_max, V_MAX)
    w, vl = np.zeros(H), float(vl0)
    for s in range(H):
        w[s] = feasible_accel(lo if brake else hi, vl, (lo, hi), T, v_hi, scenario.vl_min)
        vl += T * w[s]
    return w


def stop_travel(speed: float, decel: float, T: float, c: float) -> float:
    """Travel [m] of a vehicle at ``speed`` braking at ``decel`` until it stops (the last
    step's input ``-v/T`` stops it exactly), in the model (travel ``T v + c T^2 a`` a step)."""
    travel, v = 0.0, max(float(speed), 0.0)
    while v > 0:
        a = max(-decel, -v / T)
        travel += T * v + c * T * T * a
        v = 0.0 if a > -decel else v + T * a
    return travel


def braking_pieces(decel: float, T: float, c: float, v_max: float):
    """``(alpha, beta)`` with ``stop_travel(v) = max_k alpha_k v + beta_k`` on ``[0, v_max]``.

    With ``v = k b T + r``, ``r in [0, bT)``: ``k`` full steps and a last one of input
    ``-r/T``, so ``D(v) = sum_{j<k} (T (v - j bT) - c T^2 b) + (1 - c) T r``, linear in
    ``v`` with slope ``(k + 1 - c) T`` increasing in ``k`` and continuous at the breaks:
    convex piecewise linear, hence the maximum of its pieces."""
    bT = decel * T
    K = math.ceil(v_max / bT) + 1
    k = np.arange(K)
    alpha = (k + 1 - c) * T
    beta = -T * bT * k * (k - 1) / 2 - k * c * T * T * decel - (1 - c) * T * k * bT
    return alpha, beta


def worst_gap_offsets(x0, scenario, Phi, Gw, d, *, brake: bool = True) -> np.ndarray:
    """The part of ``gap_t`` (t = 1..H) that does not depend on the ego's plan, for the lead
    that brakes hardest (``brake``: the minimum over the lead's allowed set, module docstring)
    or escapes fastest (the maximum)."""
    w = extreme_lead(x0[2], Phi.shape[0], scenario, brake=brake)
    return Phi[:, 0, :] @ np.asarray(x0, float) + Gw[:, 0, :] @ w + d[:, 0]


class RobustMPC:
    """The robust QP MPC as a user controller (:mod:`scenarios.controllers`).

    Parameters
    ----------
    scenario : scenarios.library.Scenario
        Model, bounds, ``d_safe`` (``d_max``), ``v_max``, ``v_target``, the lead's speed
        range, ``terminal_margin`` and ``horizon`` are read from it.
    horizon : int, optional
        H [steps]; default ``scenario.horizon``.
    q_v, r_a, r_j : float
        Weights of ``(v - v_target)^2`` [1/(m/s)^2], ``a^2`` and ``(a_t - a_{t-1})^2``
        [1/(m/s^2)^2].
    tol : float
        Every tightened bound is moved inwards by ``tol`` [m or m/s] so that the solver's
        1e-8 residuals never cross it (the plans then pass an exact check).

    Attributes ``infeasible_steps`` (steps braked fully because the QP had no solution),
    ``braking_steps`` (steps where full braking was the only feasible plan, :meth:`plan`),
    ``steps``, ``last_plan`` (the last plan, (H,) floats, or ``None``) and ``last_status``.
    """

    def __init__(self, scenario, horizon: int | None = None, *, q_v: float = 1.0,
                 r_a: float = 0.2, r_j: float = 1.0, tol: float = 1e-6):
        import cvxpy as cp  # an optional dependency of the benchmarks only

        self.sc, self.H, self.tol = scenario, int(horizon or scenario.horizon), float(tol)
        self.T = scenario.period
        self.c = -float(scenario.system().B[0, 0]) / self.T ** 2
        self.Phi, self.Gu, self.Gw, self.d = prediction(scenario.system(), self.H)
        decel = min(-scenario.a_min, -scenario.al_min)
        self.lead_decel = -scenario.al_min
        self.alpha, self.beta = braking_pieces(decel, self.T, self.c, scenario.v_max)
        self._cp = cp
        self._build(cp, q_v, r_a, r_j)
        self.reset(0)

    def _build(self, cp, q_v, r_a, r_j) -> None:
        sc, H = self.sc, self.H
        u = cp.Variable(H)
        self.p = {k: cp.Parameter(H) for k in ("gap", "gap_best", "v")}
        self.p["lead_stop"], self.p["a_prev"] = cp.Parameter(), cp.Parameter()
        gap = self.p["gap"] + self.Gu[:, 0, :] @ u
        v = self.p["v"] + self.Gu[:, 1, :] @ u
        D, tol = sc.d_safe + sc.terminal_margin, self.tol
        cons = [u >= sc.a_min, u <= sc.a_max, v >= 0, v <= sc.v_max - tol,
                gap >= sc.d_safe + tol, gap[H - 1] >= D + tol, v[H - 1] <= sc.v_cap - tol,
                gap[H - 1] + self.p["lead_stop"] - (self.alpha * v[H - 1] + self.beta)
                >= D + tol]
        if sc.band:
            cons.append(self.p["gap_best"] + self.Gu[:, 0, :] @ u <= sc.d_max - tol)
        moves = cp.hstack([u[0] - self.p["a_prev"], cp.diff(u)]) if H > 1 else \
            u[0] - self.p["a_prev"]
        cost = (q_v * cp.sum_squares(v - sc.v_target) + r_a * cp.sum_squares(u)
                + r_j * cp.sum_squares(moves))
        self.u, self.problem = u, cp.Problem(cp.Minimize(cost), cons)

    def reset(self, seed: int) -> None:
        """Start an episode (the controller is deterministic; ``seed`` is unused)."""
        self.a_prev, self.infeasible_steps, self.braking_steps, self.steps = 0.0, 0, 0, 0
        self.last_plan: np.ndarray | None = None
        self.last_status = ""

    def _set(self, x, a_prev: float) -> None:
        """The QP's parameters for the state ``x`` after the input ``a_prev``."""
        w = extreme_lead(x[2], self.H, self.sc, brake=True)
        self.p["gap"].value = worst_gap_offsets(x, self.sc, self.Phi, self.Gw, self.d)
        self.p["gap_best"].value = worst_gap_offsets(x, self.sc, self.Phi, self.Gw, self.d,
                                                     brake=False)
        self.p["v"].value = self.Phi[:, 1, :] @ x + self.d[:, 1]
        self.p["lead_stop"].value = stop_travel(x[2] + self.T * w.sum(), self.lead_decel,
                                                self.T, self.c)
        self.p["a_prev"].value = float(a_prev)

    def slack(self, plan) -> float:
        """The smallest margin of ``plan`` (H,) in the QP's constraints at the state last
        given to :meth:`plan` (>= 0: it meets every one)."""
        sc, u, p = self.sc, np.asarray(plan, float), self.p
        gap = p["gap"].value + self.Gu[:, 0, :] @ u
        v = p["v"].value + self.Gu[:, 1, :] @ u
        D, tol = sc.d_safe + sc.terminal_margin, self.tol
        term = gap[-1] + p["lead_stop"].value - np.max(self.alpha * v[-1] + self.beta)
        parts = [u - sc.a_min, sc.a_max - u, v, sc.v_max - tol - v, gap - sc.d_safe - tol,
                 [gap[-1] - D - tol, sc.v_cap - tol - v[-1], term - D - tol]]
        if sc.band:
            parts.append(sc.d_max - tol - (p["gap_best"].value + self.Gu[:, 0, :] @ u))
        return float(min(np.min(q) for q in parts))

    def braking_plan(self, x) -> np.ndarray:
        """Full braking, the last step stopping the ego exactly (never reversing)."""
        v, plan = float(x[1]), np.zeros(self.H)
        for t in range(self.H):
            plan[t] = max(self.sc.a_min, -max(v, 0.0) / self.T)
            v += self.T * plan[t]
        return plan

    def _no_reverse(self, plan, v: float) -> np.ndarray:
        """``plan`` clipped to the bounds and to ``a_t >= -v_t / T`` (solver residuals of
        1e-10 must not predict a reversing ego)."""
        out = np.clip(np.asarray(plan, float), self.sc.a_min, self.sc.a_max)
        for t in range(self.H):
            out[t] = max(out[t], -max(v, 0.0) / self.T)
            v += self.T * out[t]
        return out

    def plan(self, x, a_prev: float = 0.0) -> np.ndarray | None:
        """The QP's plan (H,) [m/s^2] from the state ``x = (gap, v, vl)`` after the input
        ``a_prev``, or ``None`` when the QP is infeasible.

        When the solver reports no solution but full braking meets every constraint
        (``slack >= -1e-9``: the feasible set has shrunk to that one plan, where an
        interior-point method may report infeasibility), the plan is full braking and
        ``last_status`` says ``"braking"``; otherwise ``"optimal"`` or ``"infeasible"``."""
        x = np.asarray(x, float)
        self._set(x, a_prev)
        try:
            self.problem.solve(solver=self._cp.CLARABEL)
            solved = self.problem.status == self._cp.OPTIMAL and self.u.value is not None
        except self._cp.SolverError:
            solved = False
        if solved:
            self.last_status = "optimal"
            return self._no_reverse(self.u.value, x[1])
        brake = self.braking_plan(x)
        self.last_status = "braking" if self.slack(brake) >= -1e-9 else "infeasible"
        return brake if self.last_status == "braking" else None

    def act(self, observation) -> float:
        """The first input of the QP's plan; full braking when the QP is infeasible (counted
        in ``infeasible_steps``; ``braking_steps`` counts the steps whose only feasible plan
        was full braking, see :meth:`plan`)."""
        self.steps += 1
        plan = self.plan(observation, self.a_prev)
        self.last_plan = plan
        self.infeasible_steps += plan is None
        self.braking_steps += self.last_status == "braking"
        a = self.sc.a_min if plan is None else float(plan[0])
        self.a_prev = a
        return a
