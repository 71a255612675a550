"""Sound infinity-norm Lipschitz bounds of STL robustness through linear dynamics (paper Sec. 3,
paragraph "Lipschitz Bounds for Linear Dynamics and STL Predicates").

The CEGIS loop removes from the input space an infinity-norm box of radius
``(eps + |rho(u, w)|) / L_u`` around a refuted ``u`` (Lemma 2's proof), and the adversary side
likewise with ``L_w``. That is sound only if, for all ``u, u'`` and ``w``,

.. math:: |\\rho(\\varphi, u, w) - \\rho(\\varphi, u', w)| \\le L_u \\, \\|u - u'\\|_\\infty

where ``u`` is the whole flattened input sequence ``u_flat = (u_0, ..., u_{H-1})``.

The constant is the 1-norm of each predicate's gradient through the dynamics (an affine
function of ``(u_flat, w_flat)``, :class:`~synth.systems.AffineForm`), maximized over the
(predicate, step) pairs that ``rho(phi, t)`` reads (:func:`~synth.stl.read_times`), computed
exactly in Fractions and rounded up to the next float. It is sound for the infinity-norm boxes,
and the paper's largest singular value is not; proof: docs/design.md, section 'Lipschitz
bounds: the 1-norm of the gradient'.

A bound of ``0`` means ``rho(phi, t)`` does not depend on that side at all (e.g. the formula
reads only ``x_0`` and inputs nobody controls). Callers must not divide by it: with ``L_u = 0``
one refuting ``w*`` refutes every ``u`` (remove all of ``U``: radius infinity), and with
``L_w = 0`` the environment's choice is irrelevant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

from .clock import ticker
from .errors import ProblemError
from .stl import Formula, Pred
from .systems import LinearSystem, check_formula

__all__ = [
    "LipschitzBounds",
    "PredicateGradient",
    "ReadBound",
    "lipschitz_bounds",
    "predicate_gradient",
]


def ceil_float(x: Fraction) -> float:
    """The smallest float ``>= x`` (exact rounding up; the float bound is then sound)."""
    f = float(x)
    if Fraction(f) < x:
        f = math.nextafter(f, math.inf)
    return f


@dataclass(frozen=True, slots=True)
class PredicateGradient:
    """Exact gradient of ``lhs(k) = sum_i c_i s_i(k)`` of a predicate at step ``k`` with respect
    to ``u_flat`` (length ``H*n_u``, time-major) and ``w_flat`` (length ``H*n_w``). The
    robustness gradient is ``pred.sign`` times this."""

    g_u: tuple[Fraction, ...]
    g_w: tuple[Fraction, ...]

    @property
    def L_u(self) -> Fraction:
        return sum((abs(g) for g in self.g_u), Fraction(0))

    @property
    def L_w(self) -> Fraction:
        return sum((abs(g) for g in self.g_w), Fraction(0))


@dataclass(frozen=True, slots=True)
class ReadBound:
    """The exact Lipschitz constants of one predicate read at one absolute step."""

    pred: Pred
    step: int
    L_u: Fraction
    L_w: Fraction


@dataclass(frozen=True, slots=True)
class LipschitzBounds:
    """Lipschitz constants of ``rho(phi, t)`` in ``u_flat`` and ``w_flat`` (infinity norm).

    ``L_u``, ``L_w`` are floats rounded up from the exact values ``L_u_exact``, ``L_w_exact``;
    ``0.0`` means no dependence (see the module docstring for how to treat it). ``reads`` holds
    the per-(predicate, step) constants, sorted by step; ``argmax_u``/``argmax_w`` the read that
    attains each maximum (``None`` when the formula has no predicates).
    """

    L_u: float
    L_w: float
    L_u_exact: Fraction
    L_w_exact: Fraction
    reads: tuple[ReadBound, ...] = ()
    argmax_u: ReadBound | None = None
    argmax_w: ReadBound | None = None


def predicate_gradient(p: Pred, system: LinearSystem, H: int, k: int) -> PredicateGradient:
    """The exact gradient of ``p``'s left-hand side at absolute step ``k`` of a horizon-``H``
    run, in ``u_flat`` and ``w_flat``.

    Raises :class:`~synth.errors.ProblemError` for unknown signals, inputs/disturbances read at
    ``k >= H`` or states at ``k > H``.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ProblemError(f"the read step must be an integer >= 0, got {k!r}")
    check_formula(p, system, H, k)
    aff = system.affine(H, exact=True)
    n_u, n_w = system.n_u, system.n_w
    g_u = [Fraction(0)] * (H * n_u)
    g_w = [Fraction(0)] * (H * n_w)
    for name, c in p.terms:
        kind = system.kind(name)
        if kind == "state":
            r = system.states.index(name)
            # Gu_k only has blocks i < k; the rest of the row is zero
            for j in range(k * n_u):
                g_u[j] += c * aff.Gu[k, r, j]
            for j in range(k * n_w):
                g_w[j] += c * aff.Gw[k, r, j]
        elif kind == "input":
            g_u[k * n_u + system.inputs.index(name)] += c
        else:
            g_w[k * n_w + system.disturbances.index(name)] += c
    return PredicateGradient(tuple(g_u), tuple(g_w))


def lipschitz_bounds(phi: Formula, system: LinearSystem, H: int, t: int = 0) -> LipschitzBounds:
    """Sound infinity-norm Lipschitz constants of ``rho(phi, t)`` in ``u_flat`` and ``w_flat``.

    Parameters
    ----------
    phi : the formula
    system : the linear dynamics
    H : the horizon (inputs/disturbances exist at steps ``0..H-1``, states at ``0..H``)
    t : the step at which ``rho(phi, t)`` is evaluated

    Returns
    -------
    LipschitzBounds with

    .. math:: L_u = \\max_{(p, k) \\in \\mathrm{reads}(\\varphi, t)} \\|\\nabla_{u} p(k)\\|_1,
              \\qquad L_w = \\max_{(p, k)} \\|\\nabla_{w} p(k)\\|_1

    (exact, then rounded up to floats): the sound constant for the infinity-norm boxes of the
    CEGIS loop, which the paper's largest singular value is not (proof: docs/design.md,
    section 'Lipschitz bounds: the 1-norm of the gradient').

    Raises
    ------
    SolverTimeout
        inside a solve whose time budget runs out (:mod:`synth.clock`).
    ProblemError
        when ``phi`` names a signal the system does not have (the message lists both), or
        reads an input/disturbance at a step ``>= H`` or a state at a step ``> H``.
    """
    reads = check_formula(phi, system, H, t)
    # grouping by the predicate's left-hand side: op and constant do not change the gradient
    per_lhs: dict[tuple, list[int]] = {}
    rep: dict[tuple, Pred] = {}
    for p, steps in reads.items():
        per_lhs.setdefault(p.terms, []).extend(steps)
        rep.setdefault(p.terms, p)
    out: list[ReadBound] = []
    # inside a solve: a read at a time, within its budget (synth.clock)
    clock = ticker("computing the Lipschitz constants")
    for terms, steps in per_lhs.items():
        p = rep[terms]
        for k in sorted(set(steps)):
            if clock is not None:
                clock.tick()
            g = predicate_gradient(p, system, H, k)
            out.append(ReadBound(p, k, g.L_u, g.L_w))
    out.sort(key=lambda r: r.step)
    best_u = max(out, key=lambda r: r.L_u, default=None)
    best_w = max(out, key=lambda r: r.L_w, default=None)
    Lu = best_u.L_u if best_u is not None else Fraction(0)
    Lw = best_w.L_w if best_w is not None else Fraction(0)
    return LipschitzBounds(ceil_float(Lu), ceil_float(Lw), Lu, Lw, tuple(out), best_u, best_w)
