r"""A rigid-tube MPC for the platoon's gap band (Chisci, Rossiter and Zappa 2001).

The platoon (``d_max > 0``) must keep ``gap in [d_safe, d_max]`` while the lead accelerates in
``[al_min, al_max]``. In the relative coordinates ``z = (e, r)``, ``e = gap - d_mid``,
``r = vl - v``, the exact model (``scenario.system()``) reads

.. math::

    z' = A z + B a + G a_l, \quad A = \begin{bmatrix}1 & T\\0 & 1\end{bmatrix},\;
    B = (B_{gap}, -B_v),\; G = (C_{gap}, C_{v_l}).

*Ancillary feedback.* ``a = K z + c`` with ``K = (k_p, k_v)`` the platoon's band law
(``scenario.spec().feedback``: ``a = 2 e + 4 r``), ``A_K = A + B K`` stable with real
eigenvalues. Each step the nominal starts at the measured state and the QP chooses the
offsets ``c_0..c_{H-1}``; the applied input is ``a_0 = K z_0 + c_0``, i.e. the nominal input
plus ``K (x - x_nominal)`` with ``x_nominal = x`` at the current step (Chisci's form of
the tube: the deviation predicted ``i`` steps ahead is ``sum_{j<i} A_K^j G w_j``).

*Tightening.* The disturbance enters as the symmetric box ``|a_l| <= w`` (``w = max(|al_min|,
|al_max|)``, which contains ``W``; nominal ``a_l = 0``). A linear constraint ``h z <= b`` at
prediction step ``i`` is imposed on the nominal as ``h z_i <= b - s_i(h)``, with the
``i``-step reachable set's support ``s_i(h) = w sum_{j<i} |h A_K^j G|`` (closed form,
:func:`support_sum`); the inputs likewise with ``h = K``. Constraints: the band ``|e| <=
(d_max - d_safe)/2``, the input set, and ``vl_max - v_max <= r <= vl_min`` (which keeps ``0
<= v <= v_max`` for any lead speed in ``[vl_min, vl_max]``).

*Terminal set.* ``z_H in T = {|M z|_j <= rho_j}`` with ``M = V^{-1}`` (``V`` the eigenvectors
of ``A_K``): in these coordinates ``A_K`` is diagonal, so ``T`` is kept by ``z -> A_K z +
A_K^H G w`` iff ``|lambda_j| rho_j + w |M A_K^H G|_j <= rho_j``, and it must lie in every
constraint tightened by the whole disturbance-reachable set (``s_inf``, the minimal robust
positively invariant set's support, summed with a geometric tail bound). ``rho`` is the
smallest invariant size scaled up as far as the constraints allow (:func:`terminal_set`).
Then the shifted offsets ``(c_1, .., c_{H-1}, 0)`` are feasible at the next step for every
disturbance (recursive feasibility, as in Chisci et al. 2001): proof: docs/design.md,
section 'Tube MPC: recursive feasibility of the shifted offsets'.

Solver: Clarabel via cvxpy with parameters, as :mod:`scripts.comparators.robust_mpc` (the
same reasons). An infeasible QP (a start outside the tube's reach) plays the band law itself,
counted in ``infeasible_steps``.

Run it: ``rhsim run platoon --controller scripts/comparators/tube_mpc.py:TubeMPC``.
"""

from __future__ import annotations

import numpy as np

from synth.errors import ProblemError

__all__ = ["TubeMPC", "relative_model", "support_sum", "terminal_set"]

_TAIL_TERMS = 400  # terms of the reachable-set sums before the geometric tail bound


def relative_model(scenario):
    """``(A, B, G, K)`` of the relative coordinates ``z = (gap - d_mid, vl - v)`` (floats)."""
    sysm = scenario.system()
    Ab, Bb, Cb = (np.asarray(m, float) for m in (sysm.A, sysm.B, sysm.C))
    T = Ab[0, 2]
    A = np.array([[1.0, T], [0.0, 1.0]])
    B = np.array([Bb[0, 0], -Bb[1, 0]])
    G = np.array([Cb[0, 0], Cb[2, 0]])
    fb = scenario.spec().feedback
    if fb is None:
        raise ProblemError(f"the tube MPC needs a band (d_max > 0); scenario "
                           f"{scenario.name!r} has none", key="d_max")
    F = [float(x) for x in fb[0][0]]  # a = F (gap, v, vl) + f = kp e + kv r
    return A, B, G, np.array([F[0], F[2]])


def support_sum(h, AK, G, w: float, i: int | None) -> float:
    """``s_i(h) = w sum_{j<i} |h A_K^j G|``; ``i = None`` is the infinite sum (the minimal
    robust positively invariant set's support), a sound upper bound: :data:`_TAIL_TERMS`
    terms plus ``sum_k |(hV)_k| |(V^-1 G)_k| |lambda_k|^N / (1 - |lambda_k|)``."""
    h = np.asarray(h, float)
    n = _TAIL_TERMS if i is None else i
    total, g = 0.0, np.asarray(G, float)
    for _ in range(n):
        total += abs(h @ g)
        g = AK @ g
    if i is None:
        lam, V = np.linalg.eig(AK)
        coef = np.abs(h @ V) * np.abs(np.linalg.solve(V, G))
        total += float(np.sum(np.real(coef * np.abs(lam) ** n / (1 - np.abs(lam)))))
    return float(w * total)


def _constraints(scenario, K):
    """Rows ``(h, b)`` of ``h z <= b`` (band, relative speed) and of the input's bounds
    ``K z <= a_max``, ``-K z <= -a_min`` (the input ``K z + c`` carries its offset ``c``)."""
    half = (scenario.d_max - scenario.d_safe) / 2
    states = [((1.0, 0.0), half), ((-1.0, 0.0), half), ((0.0, 1.0), scenario.vl_min),
              ((0.0, -1.0), scenario.v_max - scenario.vl_max)]
    inputs = [(tuple(K), scenario.a_max), (tuple(-K), -scenario.a_min)]
    return states, inputs


def terminal_set(AK, G, w: float, H: int, rows) -> tuple[np.ndarray, np.ndarray]:
    """``(M, rho)`` of the terminal set ``{|M z| <= rho}`` (module docstring).

    Raises ProblemError when ``A_K`` has complex or unstable eigenvalues, or when even the
    smallest invariant set does not fit the constraints tightened by ``s_inf``."""
    lam, V = np.linalg.eig(AK)
    if np.iscomplexobj(lam) and np.any(np.abs(np.imag(lam)) > 1e-12):
        raise ProblemError("the tube's feedback A + B K has complex eigenvalues", key="d_max")
    lam, V = np.real(lam), np.real(V)
    if np.max(np.abs(lam)) >= 1:
        raise ProblemError("the tube's feedback A + B K is not stable", key="d_max")
    M = np.linalg.inv(V)
    g = np.abs(M @ np.linalg.matrix_power(AK, H) @ G) * w
    rho_min = g / (1 - np.abs(lam)) + 1e-9
    room = [(b - support_sum(h, AK, G, w, None)) / float(np.abs(np.asarray(h) @ V) @ rho_min)
            for h, b in rows]
    sigma = min(room)
    if sigma < 1:
        raise ProblemError("the band is too narrow for the tube: the disturbance-reachable set "
                           "of the feedback law leaves no terminal set inside the tightened "
                           "constraints", key="d_max")
    return M, rho_min * sigma


class TubeMPC:
    """The rigid-tube MPC as a user controller (:mod:`scenarios.controllers`).

    Parameters
    ----------
    scenario : scenarios.library.Scenario
        A band scenario (``d_max > 0``, the bundled ``platoon``).
    horizon : int, optional
        H [steps]; default ``scenario.horizon``.
    q_e, q_r, r_a, r_j : float
        Weights of ``e^2`` [1/m^2], ``r^2`` [1/(m/s)^2], ``a^2`` and ``(a_t - a_{t-1})^2``.

    Attributes ``infeasible_steps``, ``steps`` and ``last_plan`` (the nominal inputs
    ``K z_i + c_i``, (H,), or ``None``), as :class:`scripts.comparators.robust_mpc.RobustMPC`.
    """

    def __init__(self, scenario, horizon: int | None = None, *, q_e: float = 1.0,
                 q_r: float = 0.1, r_a: float = 0.05, r_j: float = 0.1):
        import cvxpy as cp  # an optional dependency of the benchmarks only

        self.sc, self.H = scenario, int(horizon or scenario.horizon)
        A, B, self.G, self.K = relative_model(scenario)
        self.AK = A + np.outer(B, self.K)
        self.B = B
        self.w = max(abs(scenario.al_min), abs(scenario.al_max))
        self.mid = (scenario.d_safe + scenario.d_max) / 2
        self.law = scenario.spec().safe_action
        states, inputs = _constraints(scenario, self.K)
        self.M, self.rho = terminal_set(self.AK, self.G, self.w, self.H, states + inputs)
        self._cp = cp
        self._build(cp, states, (q_e, q_r, r_a, r_j))
        self.reset(0)

    def _predict(self):
        """``z_i = P_i z_0 + Q_i c`` for i = 0..H: P (H+1, 2, 2), Q (H+1, 2, H)."""
        H = self.H
        P, Q = np.zeros((H + 1, 2, 2)), np.zeros((H + 1, 2, H))
        P[0] = np.eye(2)
        for i in range(H):
            P[i + 1] = self.AK @ P[i]
            Q[i + 1] = self.AK @ Q[i]
            Q[i + 1][:, i] += self.B
        return P, Q

    def _build(self, cp, states, weights) -> None:
        H, (q_e, q_r, r_a, r_j) = self.H, weights
        P, Q = self._predict()
        c = cp.Variable(H)
        self.z0, self.a_prev_p = cp.Parameter(2), cp.Parameter()
        # stacked, so cvxpy maps the parameters in a few matrix products per solve
        z_next = [P[1:, j, :] @ self.z0 + Q[1:, j, :] @ c for j in range(2)]  # steps 1..H
        a = (np.einsum("j,ijk->ik", self.K, P[:H]) @ self.z0
             + (np.einsum("j,ijk->ik", self.K, Q[:H]) + np.eye(H)) @ c)
        cons = []
        for h, b in states:
            s = np.array([support_sum(h, self.AK, self.G, self.w, i) for i in range(1, H + 1)])
            cons.append(h[0] * z_next[0] + h[1] * z_next[1] <= b - s)
        s_a = np.array([support_sum(self.K, self.AK, self.G, self.w, i) for i in range(H)])
        cons += [a <= self.sc.a_max - s_a, a >= self.sc.a_min + s_a,
                 cp.abs(self.M @ (P[H] @ self.z0 + Q[H] @ c)) <= self.rho]
        moves = cp.hstack([a[0] - self.a_prev_p, cp.diff(a)]) if H > 1 else a[0] - self.a_prev_p
        cost = (q_e * cp.sum_squares(z_next[0]) + q_r * cp.sum_squares(z_next[1])
                + r_a * cp.sum_squares(a) + r_j * cp.sum_squares(moves))
        self.a, self.problem = a, cp.Problem(cp.Minimize(cost), cons)

    def reset(self, seed: int) -> None:
        """Start an episode (deterministic; ``seed`` is unused)."""
        self.a_prev, self.infeasible_steps, self.steps = 0.0, 0, 0
        self.last_plan: np.ndarray | None = None

    def plan(self, x, a_prev: float = 0.0) -> np.ndarray | None:
        """The nominal inputs (H,) [m/s^2] from ``x = (gap, v, vl)``, or ``None`` when the QP
        is infeasible or the solver fails."""
        gap, v, vl = (float(t) for t in x)
        self.z0.value = np.array([gap - self.mid, vl - v])
        self.a_prev_p.value = float(a_prev)
        try:
            self.problem.solve(solver=self._cp.CLARABEL)
        except self._cp.SolverError:
            return None
        if self.problem.status != self._cp.OPTIMAL or self.a.value is None:
            return None
        return np.asarray(self.a.value, float)

    def act(self, observation) -> float:
        """``a_0 = K z_0 + c_0`` (the nominal starts at the measured state); the band law
        itself, counted, when the QP is infeasible."""
        self.steps += 1
        plan = self.plan(observation, self.a_prev)
        self.last_plan = plan
        if plan is None:
            self.infeasible_steps += 1
            a = float(self.law(np.asarray(observation, float))[0])
        else:
            a = float(np.clip(plan[0], self.sc.a_min, self.sc.a_max))
        self.a_prev = a
        return a
