"""Vectorized quantitative (robust) semantics of STL (paper Sec. 2.2, Eq. robust_STL, plus Until).

A whole trace goes in and a whole trace comes out per node, as float64 numpy arrays:

.. math::

    \\rho(\\mu \\ge k, t) = \\mu(\\xi_t) - k, \\qquad
    \\rho(\\lnot\\varphi, t) = -\\rho(\\varphi, t), \\qquad
    \\rho(\\varphi \\land \\psi, t) = \\min(\\rho(\\varphi, t), \\rho(\\psi, t)),

    \\rho(G_{[a,b]}\\varphi, t) = \\min_{t' \\in [t+a, t+b]} \\rho(\\varphi, t'), \\qquad
    \\rho(F_{[a,b]}\\varphi, t) = \\max_{t' \\in [t+a, t+b]} \\rho(\\varphi, t'),

    \\rho(\\varphi\\,U_{[a,b]}\\,\\psi, t) = \\max_{t' \\in [t+a, t+b]}
        \\min\\Big(\\rho(\\psi, t'), \\min_{t'' \\in [t, t'-1]} \\rho(\\varphi, t'')\\Big)

with ``<=``/``<`` predicates giving ``k - mu``, ``true`` = +inf, ``false`` = -inf,
``|`` = max, ``a -> b`` = ``max(-rho(a), rho(b))`` and the empty inner min of Until = +inf.
``rho(phi, t) > 0`` implies ``(xi, t) |= phi`` and ``rho(phi, t) < 0`` implies it does not.

Alignment: ``rho(phi, t)`` reads steps ``t .. t + horizon(phi)``, so on a trace of ``T`` steps
it is defined for ``t = 0 .. T - 1 - horizon(phi)``. Internally each node is asked for exactly the
``n`` leading values its parent needs (``n + b`` for the child of ``G[a,b]``/``F[a,b]``/``U[a,b]``),
which never reads past the end of the trace because ``n + horizon(node) <= T`` holds top-down.

Sliding-window min/max is the van Herk / Gil-Werman algorithm (O(n) per window whatever its
length, with block-wise ``accumulate`` forwards and backwards); for short windows a loop over the
window's *offsets* (``w - 1`` whole-array ``np.minimum`` calls) is faster and is used instead
(see ``scripts/bench/robustness.py`` for the crossover measurement). Neither loops over windows.
Until is a loop over the offsets ``k = a .. b`` with a running min of the lhs, O(b * n).

The slow, obviously-correct per-``t`` oracle is :mod:`synth.reference`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .errors import InputTypeError, TraceError
from .stl import (
    Always,
    And,
    BoolConst,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Pred,
    Until,
    horizon,
    signals,
)
from .visitor import FormulaVisitor

__all__ = ["robustness", "robustness_trace", "sliding_max", "sliding_min", "validate_trace"]

#: Windows up to this many steps use the offset loop; longer ones van Herk / Gil-Werman.
#: Measured on 2 cores, numpy 2.4: the offset loop wins below ~20 steps at T = 1e3 and below
#: ~100 steps at T = 1e5 (van Herk is ~1.5-2 ms at T = 1e5 whatever the width).
SHORT_WINDOW = 32

Signals = dict[str, np.ndarray]


# --------------------------------------------------------------------------- public API


def robustness_trace(phi: Formula, trace: Mapping[str, object]) -> np.ndarray:
    """Robustness of ``phi`` at every step whose windows fit in the trace.

    Parameters
    ----------
    phi : Formula
        The STL formula.
    trace : Mapping[str, array_like]
        Signal name -> 1-D numeric array, all of one length ``T``. Only the signals ``phi``
        reads are validated (and must be present); others are ignored. ``+-inf`` values are
        allowed, NaN is not.

    Returns
    -------
    numpy.ndarray, shape (T - horizon(phi),), float64
        ``out[t] = rho(phi, trace, t)`` for ``t = 0 .. T - 1 - horizon(phi)``.

    Raises
    ------
    TraceError
        A missing signal, ragged lengths, a non-1-D or non-numeric array, NaN, a trace shorter
        than ``horizon(phi) + 1`` steps, or a predicate evaluating to NaN (``inf - inf``).
    """
    phi = _formula(phi)
    sig, T = validate_trace(phi, trace)
    h = horizon(phi)
    if T <= h:
        raise TraceError(
            f"trace of T={T} steps is too short for a formula of horizon {h}: "
            f"need at least {h + 1} steps (rho(phi, t) reads steps t..t+{h})"
        )
    return _rho(phi, T - h, sig)


def robustness(phi: Formula, trace: Mapping[str, object], t: int = 0) -> float:
    """Robustness ``rho(phi, trace, t)`` at a single step ``t`` (default 0).

    Only the slice ``t .. t + horizon(phi)`` of the trace is evaluated, so this costs
    O(horizon) per node, not O(T).

    Raises
    ------
    TraceError
        As :func:`robustness_trace`, and when ``t < 0`` or ``t + horizon(phi) >= T``.
    """
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
        raise TraceError(f"t must be an integer step, got {t!r}")
    t = int(t)
    phi = _formula(phi)
    sig, T = validate_trace(phi, trace)
    h = horizon(phi)
    if t < 0 or t + h >= T:
        raise TraceError(
            f"cannot evaluate at t={t}: the formula has horizon {h}, so it needs steps "
            f"t..t+{h} = {t}..{t + h}, but the trace has T={T} steps (valid t: "
            + (f"0..{T - 1 - h})" if T > h else "none; the trace is too short)")
        )
    window = {name: x[t : t + h + 1] for name, x in sig.items()}
    return float(_rho(phi, 1, window)[0])


def _formula(phi) -> Formula:
    """A Formula, or formula text parsed; anything else is an InputTypeError."""
    if isinstance(phi, str):
        from .parser import parse

        return parse(phi)
    if not isinstance(phi, Formula):
        raise InputTypeError(f"phi must be an STL Formula or formula text, got "
                             f"{type(phi).__name__}")
    return phi


def validate_trace(phi: Formula, trace: Mapping[str, object]) -> tuple[Signals, int]:
    """Check the signals ``phi`` reads and convert them to float64.

    Returns ``(signals, T)``: the read signals as 1-D float64 arrays and their common length.
    A formula reading no signal (only ``true``/``false``) takes ``T`` from the whole trace.
    """
    if not isinstance(trace, Mapping):
        raise TraceError(
            f"a trace must be a mapping from signal names to 1-D arrays, got {type(trace).__name__}"
        )
    needed = sorted(signals(phi))
    missing = [n for n in needed if n not in trace]
    if missing:
        avail = ", ".join(repr(k) for k in sorted(map(str, trace))) or "none"
        raise TraceError(
            f"the formula reads signal(s) {', '.join(map(repr, missing))} not in the trace; "
            f"available signals: {avail}"
        )
    names = needed if needed else list(trace)
    if not names:
        raise TraceError("cannot infer the trace length: the formula reads no signal and the "
                         "trace is empty")
    sig: Signals = {}
    for name in names:
        sig[name] = _as_signal(name, trace[name])
    lengths = {name: x.shape[0] for name, x in sig.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{n!r}: {k}" for n, k in lengths.items())
        raise TraceError(f"signals have different lengths ({desc}); all must have one length T")
    T = next(iter(lengths.values()))
    if not needed:
        sig = {}
    return sig, T


def _as_signal(name: str, values: object) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype.kind not in "biuf":
        raise TraceError(
            f"signal {name!r} must be numeric (bool, int or float), got dtype {arr.dtype}"
        )
    if arr.ndim != 1:
        raise TraceError(
            f"signal {name!r} must be a 1-D array, got shape {arr.shape} ({arr.ndim}-D)"
        )
    arr = arr.astype(np.float64, copy=False)
    nan = np.isnan(arr)
    if nan.any():
        i = int(np.argmax(nan))
        raise TraceError(
            f"signal {name!r} contains NaN (first at index {i} of {arr.shape[0]}, "
            f"{int(nan.sum())} in all)"
        )
    return arr


# --------------------------------------------------------------------------- sliding windows


def sliding_min(x: np.ndarray, w: int) -> np.ndarray:
    """``out[i] = min(x[i : i + w])`` for ``i = 0 .. len(x) - w``; shape ``(len(x) - w + 1,)``."""
    return _sliding(x, w, np.minimum, np.inf)


def sliding_max(x: np.ndarray, w: int) -> np.ndarray:
    """``out[i] = max(x[i : i + w])`` for ``i = 0 .. len(x) - w``; shape ``(len(x) - w + 1,)``."""
    return _sliding(x, w, np.maximum, -np.inf)


def _sliding(x: np.ndarray, w: int, op: np.ufunc, pad: float) -> np.ndarray:
    n = x.shape[0]
    if not 1 <= w <= n:
        raise ValueError(f"window {w} must satisfy 1 <= w <= len(x) = {n}")
    if w <= SHORT_WINDOW:
        return _sliding_offsets(x, w, op)
    return _van_herk(x, w, op, pad)


def _sliding_offsets(x: np.ndarray, w: int, op: np.ufunc) -> np.ndarray:
    """``w - 1`` whole-array ufunc calls, O(n * w); the fast path for short windows."""
    m = x.shape[0] - w + 1
    out = x[:m].copy()
    for k in range(1, w):
        op(out, x[k : k + m], out=out)
    return out


def _van_herk(x: np.ndarray, w: int, op: np.ufunc, pad: float) -> np.ndarray:
    """van Herk / Gil-Werman: O(n) whatever ``w`` (about 3 ufunc passes over the data).

    Pad ``x`` with the identity of ``op`` to ``nb * w`` and cut it into blocks of ``w``.
    ``g`` is the running ``op`` from each block's start (forwards), ``h`` the one from each
    block's end (backwards). A window ``[i, i + w - 1]`` spans at most two blocks, so its
    value is ``op(h[i], g[i + w - 1])``.
    """
    n = x.shape[0]
    nb = -(-n // w)
    buf = np.full(nb * w, pad)
    buf[:n] = x
    g = op.accumulate(buf.reshape(nb, w), axis=1).ravel()
    # accumulate on the reversed buffer (a negative-stride view; block boundaries still align
    # because len(buf) is a multiple of w), then reverse back: the suffix op within each block.
    h = op.accumulate(buf[::-1].reshape(nb, w), axis=1).ravel()[::-1]
    return op(h[: n - w + 1], g[w - 1 : n])


# --------------------------------------------------------------------------- semantics


def _rho(phi: Formula, n: int, sig: Signals) -> np.ndarray:
    """rho(phi, t) for t = 0..n-1, shape (n,); callers guarantee that
    n + horizon(phi) <= len(every signal in sig)."""
    return _Robustness(sig).visit(phi, n)


class _Robustness(FormulaVisitor):
    """``visit(phi, n)``: the ``n`` leading values of ``rho(phi, .)`` as one float64 array."""

    __slots__ = ("sig",)

    def __init__(self, sig: Signals):
        self.sig = sig

    def visit_bool_const(self, phi: BoolConst, n: int) -> np.ndarray:
        return np.full(n, np.inf if phi.value else -np.inf)

    def visit_pred(self, phi: Pred, n: int) -> np.ndarray:
        # Coefficients converted to float once per predicate; same evaluation order as the
        # reference (c1*x1 + c2*x2 + ... - k, negated for <= / <) so the results agree exactly.
        lhs = np.zeros(n)
        with np.errstate(invalid="ignore"):  # inf - inf: reported below as a TraceError
            for name, c in phi.terms:
                lhs += float(c) * self.sig[name][:n]
        out = lhs - float(phi.const)
        if phi.sign < 0:
            np.negative(out, out=out)
        if np.isnan(out).any():
            i = int(np.argmax(np.isnan(out)))
            raise TraceError(
                f"predicate {_pred_text(phi)} evaluates to NaN at step {i} (an inf - inf from "
                f"infinite signal values of {', '.join(map(repr, phi.signals))})"
            )
        return out

    def visit_not(self, phi: Not, n: int) -> np.ndarray:
        return np.negative(self.visit(phi.arg, n))

    def visit_and(self, phi: And, n: int) -> np.ndarray:
        out = self.visit(phi.args[0], n)
        for arg in phi.args[1:]:
            np.minimum(out, self.visit(arg, n), out=out)
        return out

    def visit_or(self, phi: Or, n: int) -> np.ndarray:
        out = self.visit(phi.args[0], n)
        for arg in phi.args[1:]:
            np.maximum(out, self.visit(arg, n), out=out)
        return out

    def visit_implies(self, phi: Implies, n: int) -> np.ndarray:
        out = np.negative(self.visit(phi.lhs, n))
        return np.maximum(out, self.visit(phi.rhs, n), out=out)

    def visit_always(self, phi: Always, n: int) -> np.ndarray:
        inner = self.visit(phi.arg, n + phi.b)
        return sliding_min(inner[phi.a :], phi.b - phi.a + 1)

    def visit_eventually(self, phi: Eventually, n: int) -> np.ndarray:
        inner = self.visit(phi.arg, n + phi.b)
        return sliding_max(inner[phi.a :], phi.b - phi.a + 1)

    def visit_until(self, phi: Until, n: int) -> np.ndarray:
        a, b = phi.a, phi.b
        # lhs is read at offsets 0 .. b-1 only (stl.horizon): n + b - 1 leading values
        lhs = self.visit(phi.lhs, n + b - 1) if b > 0 else None
        rhs = self.visit(phi.rhs, n + b)
        # run[t] = min(lhs[t .. t+k-1]) for the current offset k (+inf while empty).
        if a == 0:
            run = np.full(n, np.inf)
        else:
            run = sliding_min(lhs[: n + a - 1], a)
        out = np.full(n, -np.inf)
        for k in range(a, b + 1):
            np.maximum(out, np.minimum(rhs[k : k + n], run), out=out)
            if k < b:
                np.minimum(run, lhs[k : k + n], out=run)
        return out


def _pred_text(p: Pred) -> str:
    lhs = " + ".join(f"{c}*{name}" for name, c in p.terms) or "0"
    return f"'{lhs} {p.op} {p.const}'"
