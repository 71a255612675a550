r"""The lane change's terminal set, proven robust control invariant by Z3 over the whole set
(docs/design.md, section "The lane change's terminal set"; the premise of the loop's
recursive-feasibility claims, sections "Recursive feasibility" and "Recursive feasibility of
the reactive tier"; paper Sec. 4, "Receding Horizon Controller").

The system is the one the loop certifies against: :meth:`LaneChange.system` (the linearized
lateral model at ``v_hat``) with :meth:`LaneChange.bounds` (car 1's ``a1`` and the model's error
box ``ex, ey, epsi``), under the assumption ``v1 in [v1_min, v1_max]``. The terminal set is
the union of three pairwise disjoint *modes*, each robustly invariant under its own affine
law ``u = F_m x + f_m`` (a lane-keeping steering law on ``(y, psi)`` and a speed law):

* ``lane0``: the ego's body wholly in lane 0 (lateral polygon ``P0`` around ``y = 0``), the
  speed tracking the lead's (``a = -k (v - vl)``) with the gap rows
  ``gap >= d + alpha (v - vl)``, ``gap >= d``;
* ``lane1-behind`` / ``lane1-ahead``: the lateral state in the polygons ``S_j`` of the
  lane-1 law (``y >= y_split``: from ``S_j`` the ego's body is wholly in lane 1 within ``j``
  steps, whatever the error does), car 1 behind (the ego speeding up to ``v_b > v1_max``,
  ``s1 <= -(L + d) - alpha (v_b - v)``) or ahead (slowing to ``v_a <= v1_min``,
  ``s1 >= L + d + alpha (v - v_a)``), and a gap to the lead sized for the ``j`` steps the
  ego may still overlap lane 0 (``gap >= d + j T (v_b - vl)``, resp. ``d + j T (v - vl)``).

Z3 decides, per mode, one universally quantified sentence of linear real arithmetic with the
model's exact rationals (:func:`prove_lane_change_terminal`): for every state in the mode
meeting the assumption, every ``w = (a1, ex, ey, epsi)`` in ``W`` after which the assumption
still holds, the law's input lies in ``U``, the guarantee holds at ``x`` and ``x'``, and
``x'`` is in the same mode. It also decides that the modes are pairwise disjoint and not
empty. The polygons are computed in floats with the error box inflated by
``POLY_INFLATE`` and rounded to short rationals; only the Z3 answer is the proof.

:class:`ContinuationTier` is the loop's side of the claim: the last certified plan or
strategy continued by one step, its appended row playing the law of the mode its window ended
in (the causal analogue of the shifted plan), checked exactly.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache

import numpy as np
import z3

from synth.smt import holds, in_set, q, symbolic_trace, value_of
from synth.stl import conj, disj, pred
from synth.systems import make_set

from .lateral import LANE_WIDTH, LENGTH, STATES, WIDTH

__all__ = ["ContinuationTier", "LaneChangeTerminal", "Mode", "TerminalProof",
           "lane_change_terminal", "prove_lane_change_terminal"]

POLY_INFLATE = 1.01  # the polygons are computed for the error box times this (a margin)
K_SPEED = Fraction(1, 2)  # [1/s] the speed laws' gain
K_Y, K_PSI = Fraction(3, 500), Fraction(9, 25)  # delta = -K_Y (y - yc) - K_PSI psi
Y_SPLIT = Fraction(1)  # [m] lane1 modes start here (lane0 ends at 2 - w < 1)
J_MAX = 40  # the deepest clock of the lane1 modes


@dataclass(frozen=True)
class Mode:
    """One mode of the terminal set: its ``name``, its ``formula`` over the states, and the
    affine law ``u = F x + f`` (exact) it is invariant under."""

    name: str
    formula: object
    F: tuple
    f: tuple
    entry: object = None  # a lane-1 mode's speed and room rows (its lateral clock left out)

    def law(self, x) -> np.ndarray:
        """The law at a float state (the input the proof speaks of, as floats)."""
        xs = [Fraction(float(xi)) for xi in x]
        return np.array([float(sum(c * xi for c, xi in zip(row, xs, strict=True)) + fi)
                         for row, fi in zip(self.F, self.f, strict=True)])


@dataclass(frozen=True)
class LaneChangeTerminal:
    """The modes and their union (``formula``, the spec's terminal)."""

    modes: tuple[Mode, ...]
    clock: int  # J: the lane1 modes' deepest clock

    @property
    def formula(self):
        return disj(*(m.formula for m in self.modes))

    def mode_of(self, x) -> Mode | None:
        """The mode holding the float state ``x`` (by the formulas' robustness, in floats),
        or ``None``."""
        for m in self.modes:
            if _holds(m.formula, x):
                return m
        return None


def _holds(phi, x) -> bool:
    from synth.robustness import robustness_trace

    trace = {n: np.array([float(x[i])]) for i, n in enumerate(STATES)}
    return bool(robustness_trace(phi, trace)[0] >= 0)


# ----------------------------------------------------------------------------- polygons


def _verts(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = len(b)
    i, j = np.array(list(itertools.combinations(range(n), 2))).T
    M = np.stack([H[i], H[j]], axis=1)
    det = np.linalg.det(M)
    ok = np.abs(det) > 1e-14
    rhs = np.stack([b[i], b[j]], axis=1)[ok]
    V = np.linalg.solve(M[ok], rhs[..., None])[..., 0]
    V = V[np.all(V @ H.T <= b + 1e-9 * (1 + np.abs(b)), axis=1)]
    if not len(V):
        raise ValueError("empty polygon")
    return V


def _reduce(H: np.ndarray, b: np.ndarray):
    """Normalized, deduplicated, irredundant rows and the vertices."""
    n = np.linalg.norm(H * [1.0, 0.02], axis=1)
    H, b = H / n[:, None], b / n
    keep: list[int] = []
    for r in range(len(b)):
        same = next((k for k in keep if np.allclose(H[r], H[k], atol=1e-10)), None)
        if same is None:
            keep.append(r)
        else:
            b[same] = min(b[same], b[r])
    H, b = H[keep], b[keep]
    V = _verts(H, b)
    act = [r for r in range(len(b)) if np.sum(np.abs(V @ H[r] - b[r]) <= 1e-9 * (1 + abs(b[r])))
           >= 2]
    return H[act], b[act], V


def _mrpi(Acl, E, H, b, iters: int = 200):
    """The largest robust invariant subset of ``{H z <= b}`` under ``z' = Acl z + w``,
    ``|w_i| <= E_i`` (the pre-image iteration, finitely determined for these sets)."""
    H, b, V = _reduce(H, b)
    for _ in range(iters):
        Hn, bn = H @ Acl, b - np.abs(H) @ E
        if np.all((V @ Hn.T).max(0) <= bn + 1e-12):
            return H, b, V
        H, b, V = _reduce(np.vstack([H, Hn]), np.concatenate([b, bn]))
    raise RuntimeError("the invariant-set iteration did not converge")


def _rows_exact(H, b, shift, digits: int = 10**6):
    """Float rows over ``(e, psi)`` as exact predicates over ``(y, psi)`` with ``y = e +
    shift``: ``h_y y + h_psi psi <= b + h_y shift`` (short rationals)."""
    out = []
    for (hy, hp), bi in zip(H, b, strict=True):
        cy = Fraction(hy).limit_denominator(digits)
        cp = Fraction(hp).limit_denominator(digits)
        rhs = Fraction(bi).limit_denominator(digits) + cy * shift
        coef = {k: c for k, c in (("y", cy), ("psi", cp)) if c}
        out.append(pred(coef, "<=", rhs))
    return out


# ----------------------------------------------------------------------------- the set


def lane_change_terminal(sc, *, margin: Fraction = Fraction(1)) -> LaneChangeTerminal:
    """The terminal set of the lane-change scenario ``sc`` (module docstring). ``margin``
    scales the speed terms ``alpha`` of the gap and room rows (1: the proven set; 0 removes
    them, a deliberately broken set for the tests)."""
    return _terminal(_key(sc), Fraction(margin))


def _key(sc) -> tuple:
    return (sc.v_hat, sc.policy_frequency, sc.simulation_frequency, sc.dv, sc.psi_max,
            sc.delta_max, sc.a_min, sc.a_max, sc.v1_min, sc.v1_max, sc.d_safe,
            tuple(sorted((k, float(v[0]), float(v[1])) for k, v in sc.bound().bounds().items())))


@lru_cache(maxsize=8)
def _terminal(key, margin: Fraction) -> LaneChangeTerminal:
    (vh, pf, sf, dv, psi_max, D, _, _, v1_min, v1_max, d_safe, box) = key
    from .lateral import lane_change_matrices

    A, B, _ = lane_change_matrices(Fraction(vh), pf, sf)
    iy, ip, ig = (STATES.index(n) for n in ("y", "psi", "gap"))
    box = {k: (lo, hi) for k, lo, hi in box}
    T = Fraction(1, pf)
    c = -B[ig][0] / T**2  # the ego's travel T v + c T^2 a
    # lateral: z = (e, psi), delta = -K_Y e - K_PSI psi
    Al = np.array([[float(A[iy][iy]), float(A[iy][ip])], [float(A[ip][iy]), float(A[ip][ip])]])
    Bl = np.array([float(B[iy][1]), float(B[ip][1])])
    K = np.array([-float(K_Y), -float(K_PSI)])
    Acl = Al + np.outer(Bl, K)
    E = POLY_INFLATE * np.array([float(max(abs(v) for v in box["ey"])),
                                 float(max(abs(v) for v in box["epsi"]))])
    # the ego body's half-extent at |psi| <= psi_max (LaneChange.half_width)
    lw, w = LANE_WIDTH, float(Fraction(WIDTH) / 2 + Fraction(LENGTH) / 2 * Fraction(psi_max))
    Dt = D * (1 - 1e-6)
    pm = psi_max * (1 - 1e-6)

    def lateral(yc, ylo, yhi):
        H = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], K, -K], float)
        b = np.array([yhi - yc, yc - ylo, pm, pm, Dt, Dt])
        return _mrpi(Acl, E, H, b)

    eps_road = 1e-6
    P0 = lateral(0.0, -lw / 2 + w + eps_road, lw / 2 - w - eps_road)
    P1 = lateral(lw, float(Y_SPLIT), 3 * lw / 2 - w - eps_road)
    # the clock: S_0 in lane 1 wholly (invariant), S_j = P1 & Pre(S_{j-1}), nested
    S = [_mrpi(Acl, E, np.vstack([P1[0], [-1.0, 0.0]]),
               np.concatenate([P1[1], [lw - (lw / 2 + w + eps_road)]]))]
    while len(S) <= J_MAX:
        Hp, bp, _ = S[-1]
        nxt = _reduce(np.vstack([P1[0], Hp @ Acl]), np.concatenate([P1[1], bp - np.abs(Hp) @ E]))
        S.append(nxt)
        if np.all((P1[2] @ nxt[0].T).max(0) <= nxt[1] + 1e-9):
            break  # S_j is all of P1
    J = len(S) - 1
    yc1 = Fraction(int(lw))
    lat0 = conj(*_rows_exact(P0[0], P0[1], Fraction(0)))
    clock = [conj(*_rows_exact(Hs, bs, yc1)) for Hs, bs, _ in S]

    vh, dv, d = Fraction(vh), Fraction(dv), Fraction(d_safe)
    v1_min, v1_max = Fraction(v1_min), Fraction(v1_max)
    k = K_SPEED
    alpha = margin * (1 - c * k * T) / k
    ld = Fraction(LENGTH) + d
    ex_lo = Fraction(box["ex"][0])
    v_b = min(v1_max - ex_lo / T + Fraction(3, 20), vh + dv)  # car 1 can never gain
    v_a = max(v1_min - Fraction(1, 4), vh - dv)
    band = [pred({"v": 1}, ">=", vh - dv), pred({"v": 1}, "<=", vh + dv)]
    zero7 = [Fraction(0)] * 7

    def row(**cs):
        r = list(zero7)
        for n, v in cs.items():
            r[STATES.index(n)] = Fraction(v)
        return tuple(r)

    steer = row(y=-K_Y, psi=-K_PSI)
    m0 = Mode("lane0", conj(lat0, *band, pred({"vl": 1}, ">=", vh - dv),
                            pred({"vl": 1}, "<=", vh + dv),
                            pred({"gap": 1, "v": -alpha, "vl": alpha}, ">=", d),
                            pred({"gap": 1}, ">=", d)),
              (row(v=-k, vl=k), steer), (Fraction(0), Fraction(0)))
    gap_b = [clock[0]] + [conj(clock[j], pred({"gap": 1, "vl": j * T}, ">=", d + j * T * v_b),
                               pred({"gap": 1}, ">=", d)) for j in range(1, J + 1)]
    entry_b = conj(pred({"v": 1}, ">=", vh - dv), pred({"v": 1}, "<=", v_b),
                   pred({"s1": 1, "v": -alpha}, "<=", -ld - alpha * v_b))
    m_b = Mode("lane1-behind", conj(entry_b, disj(*gap_b)), (row(v=-k), steer),
               (k * v_b, K_Y * yc1), entry_b)
    gap_a = [clock[0]] + [conj(clock[j], pred({"gap": 1, "v": -j * T, "vl": j * T}, ">=", d),
                               pred({"gap": 1}, ">=", d)) for j in range(1, J + 1)]
    entry_a = conj(pred({"v": 1}, "<=", vh + dv), pred({"v": 1}, ">=", v_a),
                   pred({"s1": 1, "v": -alpha}, ">=", ld - alpha * v_a))
    m_a = Mode("lane1-ahead", conj(entry_a, disj(*gap_a)), (row(v=-k), steer),
               (k * v_a, K_Y * yc1), entry_a)
    return LaneChangeTerminal((m0, m_b, m_a), J)


# ----------------------------------------------------------------------------- the proof


@dataclass(frozen=True)
class TerminalProof:
    """The answer of :func:`prove_lane_change_terminal`: ``status`` "proved" (every mode's
    sentence unsat when negated, the modes pairwise disjoint and non-empty),
    "counterexample" (``mode``, ``state``, ``disturbance``, ``reason``: exact numbers of a
    state of the mode whose successor under the law breaks what ``reason`` says) or
    "unknown" (a timeout, or an empty mode)."""

    status: str
    seconds: float
    reason: str = ""
    mode: str = ""
    state: tuple | None = None
    disturbance: tuple | None = None
    per_mode: dict = field(default_factory=dict)

    @property
    def proved(self) -> bool:
        return self.status == "proved"

    def summary(self) -> str:
        head = f"lane-change terminal set: {self.status}"
        if self.status == "counterexample":
            xs = ", ".join(f"{n}={float(v):.6g}" for n, v in zip(STATES, self.state, strict=True))
            head += f" in mode {self.mode} at ({xs}): {self.reason}"
        elif self.reason:
            head += f": {self.reason}"
        return head + f" [{self.seconds:.2f} s]"


def prove_lane_change_terminal(sc, terminal: LaneChangeTerminal | None = None, *,
                               only: tuple[str, ...] | None = None, disjoint: bool = True,
                               timeout_s: float = 60.0) -> TerminalProof:
    """Decide by Z3 that every mode of ``terminal`` (default: ``sc``'s) is robustly invariant
    under its law with the guarantee kept, against every ``w`` in ``W`` the assumption
    admits, and that the modes are pairwise disjoint and non-empty (module docstring).
    ``only`` restricts the invariance queries to the modes named, ``disjoint=False`` skips
    the disjointness queries (the tests split the proof; the claim is all of it)."""
    t0 = time.perf_counter()
    term = lane_change_terminal(sc) if terminal is None else terminal
    sysm = sc.system()
    bounds = sc.bounds()
    U = [make_set(bounds[n]) for n in sysm.inputs]
    W = [make_set(bounds[n]) for n in sysm.disturbances]
    guarantee, assume = sc.guarantee(), sc.assumption()
    ctx = z3.Context()
    saved = z3.z3._main_ctx
    z3.z3._main_ctx = ctx
    try:
        x = [z3.Real(f"x_{n}") for n in sysm.states]
        w = [z3.Real(f"w_{n}") for n in sysm.disturbances]
        one = {n: [x[i]] for i, n in enumerate(sysm.states)}
        per_mode = {}
        for m in term.modes:
            s = z3.Solver()
            s.set("timeout", int(timeout_s * 1000))
            s.add(holds(m.formula, one))
            if s.check() != z3.sat:
                return _done("unknown", t0, reason=f"mode {m.name} is empty", mode=m.name)
        for m1, m2 in itertools.combinations(term.modes, 2) if disjoint else ():
            s = z3.Solver()
            s.set("timeout", int(timeout_s * 1000))
            s.add(holds(m1.formula, one), holds(m2.formula, one))
            if s.check() != z3.unsat:
                return _done("counterexample", t0, mode=f"{m1.name} & {m2.name}",
                             reason="the modes overlap", state=_model(s, x))
        for m in term.modes:
            if only is not None and m.name not in only:
                continue
            t1 = time.perf_counter()
            u = [z3.Sum([q(cf) * xi for cf, xi in zip(row, x, strict=True)]) + q(fi)
                 for row, fi in zip(m.F, m.f, strict=True)]
            step = symbolic_trace(sysm, x, [u], [w])
            parts = {"the law's input is outside U": z3.And(*in_set(u, U)),
                     "the guarantee fails at x": holds(guarantee, step, 0),
                     "the guarantee fails at x'": holds(guarantee, step, 1),
                     "x' leaves the mode": holds(m.formula, step, 1)}
            s = z3.Solver()
            s.set("timeout", int(timeout_s * 1000))
            s.add(holds(m.formula, step, 0), holds(assume, step, 0), holds(assume, step, 1),
                  *in_set(w, W), z3.Not(z3.And(*parts.values())))
            ans = s.check()
            per_mode[m.name] = round(time.perf_counter() - t1, 3)
            if ans == z3.unknown:
                return _done("unknown", t0, reason=f"Z3: {s.reason_unknown()}", mode=m.name)
            if ans == z3.sat:
                mod = s.model()
                failing = [why for why, p in parts.items() if z3.is_false(mod.eval(p, True))]
                return _done("counterexample", t0, mode=m.name, reason="; ".join(failing),
                             state=_model(s, x), disturbance=tuple(value_of(mod, v) for v in w))
        return _done("proved", t0, per_mode=per_mode)
    finally:
        z3.z3._main_ctx = saved


def _model(s: z3.Solver, x) -> tuple:
    m = s.model()
    return tuple(value_of(m, v) for v in x)


def _done(status, t0, **kw) -> TerminalProof:
    return TerminalProof(status, time.perf_counter() - t0, **kw)


# ----------------------------------------------------------------------------- the loop


class ContinuationTier:
    """The last certified step's plan or strategy continued by one step, its appended row
    playing the law of the mode its window ended in (``Candidate.CONTINUED``, verdict
    "reactive"), checked exactly by :func:`mpc.tiers.reactive.certify_attempts`.

    Why it is certifiable (docs/design.md, section "The lane change's terminal set"): the
    certified window's end states form a convex set (affine in the admitted disturbances)
    inside the union of the pairwise disjoint closed modes, so inside one mode; the law of
    that mode keeps the guarantee and the mode one step further. An open-loop plan's
    continuation is the affine strategy with zero gains on its rows. ``probe`` (a list)
    records, for every step whose previous step was certified, whether the continuation
    certified, without winning (a measurement: the step then goes on to the other tiers)."""

    def __init__(self, terminal: LaneChangeTerminal, probe: list | None = None):
        from mpc.records import Decision

        self.terminal, self.probe = terminal, probe
        self.decision = Decision.REACTIVE

    def run(self, step):
        from mpc.records import Candidate
        from mpc.strategy import Played, continuation
        from mpc.tiers.base import Failed, Failure, Outcome
        from mpc.tiers.reactive import certify_attempts

        mem, w, k = step.memory, step.window, step.k
        played = mem.played
        if played is None and mem.plan is not None and w.hp == 0:
            n_u, n_w = step.system.n_u, step.system.n_w
            v = [list(r) for r in mem.plan]
            K = [[[Fraction(0)] * (t * n_w) for _ in range(n_u)] for t in range(len(v))]
            played = Played(k - 1, v, K)
        if played is None:  # the previous step was not certified (or this is the first)
            if self.probe is not None:
                return Outcome(())
            return Outcome((Failed(self.decision, Failure.NOTHING, "nothing to continue",
                                   candidate=Candidate.CONTINUED),))
        h, tail = step.history, step.plans.tail
        modes = self._modes(step, played)
        attempts = []
        for m in modes:
            cont = continuation(step.system, played, k - w.hp, k, step.problem.horizon, h.us,
                                h.ws, tail, w.x_start, w.past_w, (m.F, m.f))
            if cont is not None:
                attempts.append((Candidate.CONTINUED, f"continued, then the {m.name} law",
                                 cont))
        t0, calls = time.perf_counter(), step.calls
        out = certify_attempts(step, attempts)
        if self.probe is not None:  # a measurement: the step's clock and calls given back
            step.t0 += time.perf_counter() - t0
            step.calls = calls
            self.probe.append((k, out.won is not None, out.won.note if out.won else
                               "; ".join(out.failures)))
            return Outcome(())
        return out

    def _modes(self, step, played) -> list[Mode]:
        """The modes, the one holding the continued window's state at its last planned row
        first (the old window's end with every free disturbance 0, which the assumption
        admits when car 1 holds its speed)."""
        from mpc.strategy import continuation
        from synth.systems import step_exact

        w, h = step.window, step.history
        m0 = self.terminal.modes[0]
        cont = continuation(step.system, played, step.k - w.hp, step.k, step.problem.horizon,
                            h.us, h.ws, step.plans.tail, w.x_start, w.past_w, (m0.F, m0.f))
        if cont is None:
            return list(self.terminal.modes)
        v = cont[0]
        x = list(w.x_start)
        for t in range(len(v) - 1):
            x = step_exact(step.system, x, v[t], w.past_w[t] if t < w.hp else None)
        first = self.terminal.mode_of([float(c) for c in x])
        return sorted(self.terminal.modes, key=lambda m: m is not first)
