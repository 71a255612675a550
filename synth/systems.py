"""Signal sets and discrete-time linear systems (paper Sec. 2.1 and the paragraph "Lipschitz
Bounds for Linear Dynamics and STL Predicates").

* :class:`Box` and :class:`Choices` -- the per-coordinate sets of inputs and disturbances
  (a closed interval, or a finite set such as rock/paper/scissors = 0, 1, 2), exact
  :class:`~fractions.Fraction` bounds. :func:`make_set` builds one from a config entry.
* :class:`LinearSystem` -- the dynamics

  .. math:: x_{t+1} = A x_t + B u_t + C w_t + c

  with named coordinates, held both as float numpy arrays (for simulation) and as exact
  fractions (for everything that reaches Z3 or the Lipschitz bound). It unrolls a horizon
  ``H`` numerically (:meth:`LinearSystem.simulate`, :meth:`LinearSystem.trace`), as an exact
  affine map (:meth:`LinearSystem.affine`) and symbolically for Z3
  (:func:`synth.smt.symbolic_trace`).
* :func:`check_formula` -- every signal a formula reads is a coordinate of the system, and is
  read only at steps the horizon defines (inputs and disturbances at ``0..H-1``, states at
  ``0..H``).

Malformed matrices (wrong shape, ragged rows, non-numbers, NaN/inf) raise
:class:`~synth.errors.ShapeError`; malformed sets raise :class:`~synth.errors.BoundsError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .errors import BoundsError, ProblemError, ShapeError, ShapeTypeError, SynthError
from .stl import _NAME, Formula, read_times, to_fraction

__all__ = [
    "AffineForm",
    "Box",
    "Choices",
    "LinearSystem",
    "SignalSet",
    "check_formula",
    "make_set",
]


# --------------------------------------------------------------------------- signal sets


def _bound(value: Any, what: str) -> Fraction:
    if isinstance(value, bool):
        raise BoundsError(f"{what} must be a number, got the bool {value!r}")
    try:
        return to_fraction(value)
    except SynthError as exc:
        raise BoundsError(f"{what} must be a finite number, got {value!r}") from exc


def _rng(rng: Any) -> np.random.Generator:
    if rng is None:
        raise BoundsError("sample() needs a numpy Generator or an integer seed, got None "
                          "(no hidden randomness: pass np.random.default_rng(seed))")
    return np.random.default_rng(rng)


class _SignalSet:
    """What Box and Choices share: their width, and membership tested elementwise on arrays
    (each subclass says whether one number belongs, exactly)."""

    __slots__ = ()

    @property
    def width(self) -> Fraction:
        """``hi - lo``: 0 for a single point; for choices, the smallest interval holding all."""
        return self.hi - self.lo

    def contains(self, x: Any) -> bool | np.ndarray:
        """Whether ``x`` (a number, compared exactly; or an array, elementwise) is in the set."""
        if isinstance(x, np.ndarray):
            return np.array([self.contains(v) for v in x.ravel()], dtype=bool).reshape(x.shape)
        return self._contains(to_fraction(x))


@dataclass(frozen=True, slots=True)
class Box(_SignalSet):
    """The closed interval ``[lo, hi]`` of one scalar signal; exact, finite, ``lo <= hi``.

    >>> Box(0, "1/3").width
    Fraction(1, 3)
    """

    lo: Fraction
    hi: Fraction

    def __post_init__(self) -> None:
        lo = _bound(self.lo, "the lower bound of an interval")
        hi = _bound(self.hi, "the upper bound of an interval")
        if lo > hi:
            raise BoundsError(f"empty interval [{self.lo}, {self.hi}]: lower bound {lo} is "
                              f"greater than upper bound {hi}; expected lo <= hi")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def _contains(self, v: Fraction) -> bool:
        return bool(self.lo <= v <= self.hi)

    def sample(self, rng: np.random.Generator | int, size: int | tuple[int, ...] | None = None
               ) -> np.ndarray | float:
        """Uniform float samples in ``[lo, hi]``, of shape ``size`` (a float when ``None``)."""
        out = _rng(rng).uniform(float(self.lo), float(self.hi), size)
        # uniform draws from [lo, hi); clip guards the rounding of float(lo), float(hi)
        return np.clip(out, float(self.lo), float(self.hi)) if size is not None else float(out)

    def __str__(self) -> str:
        return f"[{self.lo}, {self.hi}]"


@dataclass(frozen=True, slots=True)
class Choices(_SignalSet):
    """A finite, non-empty set of numbers (sorted, duplicates removed), e.g. rock/paper/scissors
    as ``Choices((0, 1, 2))``."""

    values: tuple[Fraction, ...]

    def __post_init__(self) -> None:
        vals = self.values
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Iterable):
            raise BoundsError(f"choices must be a list of numbers, got {vals!r}")
        vals = list(vals)
        if not vals:
            raise BoundsError("choices must not be empty: give at least one value")
        exact = sorted({_bound(v, f"choice #{i}") for i, v in enumerate(vals)})
        object.__setattr__(self, "values", tuple(exact))

    @property
    def lo(self) -> Fraction:
        return self.values[0]

    @property
    def hi(self) -> Fraction:
        return self.values[-1]

    def _contains(self, v: Fraction) -> bool:
        return v in self.values

    def sample(self, rng: np.random.Generator | int, size: int | tuple[int, ...] | None = None
               ) -> np.ndarray | float:
        """Uniform float samples from the choices, of shape ``size`` (a float when ``None``)."""
        out = _rng(rng).choice(np.array([float(v) for v in self.values]), size)
        return out if size is not None else float(out)

    def __str__(self) -> str:
        return "{" + ", ".join(str(v) for v in self.values) + "}"


SignalSet = Box | Choices


def single_value(s: SignalSet) -> Fraction | None:
    """The only element of ``s``, or None when it has more than one."""
    if isinstance(s, Choices):
        return s.values[0] if len(s.values) == 1 else None
    return s.lo if s.lo == s.hi else None


def make_set(spec: Any) -> SignalSet:
    """A :data:`SignalSet` from a config entry.

    Accepts ``[lo, hi]`` or ``(lo, hi)`` (a :class:`Box`), ``{"choices": [...]}`` (a
    :class:`Choices`), or a ``Box``/``Choices`` (returned as is). Numbers may be int, float,
    Fraction or strings such as ``"1/3"``. Anything else -- unbounded, inf/NaN, an empty choice
    list, ``lo > hi`` -- raises :class:`~synth.errors.BoundsError`.
    """
    if isinstance(spec, (Box, Choices)):
        return spec
    if isinstance(spec, Mapping):
        if set(spec) != {"choices"}:
            raise BoundsError(f"a set given as a table must have exactly the key 'choices', "
                              f"got keys {sorted(map(str, spec))}")
        return Choices(spec["choices"])
    if isinstance(spec, (list, tuple)):
        if len(spec) != 2:
            raise BoundsError(f"an interval must be [lo, hi] (two numbers), got {len(spec)} "
                              f"entries: {list(spec)!r}")
        return Box(spec[0], spec[1])
    raise BoundsError(f"expected [lo, hi], (lo, hi) or {{'choices': [...]}}, got {spec!r}")


# --------------------------------------------------------------------------- matrices


ExactMatrix = tuple[tuple[Fraction, ...], ...]


def exact_entry(name: str, index: str, v: Any) -> Fraction:
    if isinstance(v, bool):
        raise ShapeError(f"{name}{index} must be a number, got the bool {v!r}")
    try:
        return to_fraction(v)
    except SynthError as exc:
        raise ShapeError(f"{name}{index} is not a finite number: {exc}") from exc


def _as_rows(name: str, M: Any) -> list[list[Any]] | list[Any]:
    """``M`` as nested Python lists (1-D or 2-D), raising ShapeError for other depths/raggedness."""
    if isinstance(M, np.ndarray):
        if M.ndim > 2:
            raise ShapeError(f"{name} must be a matrix, got an array with {M.ndim} dimensions "
                             f"(shape {M.shape})")
        return M.tolist() if M.ndim > 0 else [M.item()]
    if isinstance(M, (str, bytes)) or not isinstance(M, Sequence):
        raise ShapeTypeError(f"{name} must be a matrix (a list of rows or a numpy array), got "
                             f"{type(M).__name__} {M!r}")
    rows = list(M)
    if any(isinstance(r, np.ndarray) or (isinstance(r, Sequence) and not isinstance(r, str))
           for r in rows):
        out = []
        for i, r in enumerate(rows):
            if isinstance(r, np.ndarray):
                r = r.tolist()
            if isinstance(r, str) or not isinstance(r, Sequence):
                raise ShapeError(f"{name} mixes rows and numbers: entry {i} is {r!r}")
            if any(isinstance(v, (Sequence, np.ndarray)) and not isinstance(v, str) for v in r):
                raise ShapeError(f"{name} must be a matrix, got more than 2 levels of nesting")
            out.append(list(r))
        lengths = {len(r) for r in out}
        if len(lengths) > 1:
            raise ShapeError(f"{name} is ragged: its rows have lengths {[len(r) for r in out]}")
        return out
    return rows


def _matrix(name: str, M: Any, n_rows: int, n_cols: int | None, desc: str) -> ExactMatrix:
    """An exact ``n_rows x n_cols`` matrix (``n_cols`` free when None). ``None`` or an empty list
    is an ``n_rows x 0`` matrix; a 1-D list of length ``n_rows`` is a single column. ``desc``
    explains the expected shape in errors (e.g. "3 states x 1 input")."""
    if M is None:
        rows: Any = [[] for _ in range(n_rows)]
    else:
        rows = _as_rows(name, M)
        if len(rows) == 0:
            rows = [[] for _ in range(n_rows)]
        elif not isinstance(rows[0], list):
            if len(rows) != n_rows:
                raise ShapeError(f"{name} is a vector of length {len(rows)} but expected a "
                                 f"column of length {n_rows} (or a matrix): {desc}")
            rows = [[v] for v in rows]
    shape = (len(rows), len(rows[0]) if rows else 0)
    want = (n_rows, shape[1] if n_cols is None else n_cols)
    if shape != want:
        raise ShapeError(f"{name} has shape {shape} but expected {want}: {desc}")
    return tuple(tuple(exact_entry(name, f"[{i}, {j}]", v) for j, v in enumerate(r))
                 for i, r in enumerate(rows))


def _float_array(exact: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(exact, dtype=float).reshape(shape)
    arr.setflags(write=False)
    return arr


def _names(kind: str, names: Any, default_prefix: str, n: int | None) -> tuple[str, ...] | None:
    if names is None:
        return None if n is None else tuple(f"{default_prefix}{i}" for i in range(n))
    if isinstance(names, str):
        names = (names,)
    if not isinstance(names, Iterable):
        raise ShapeError(f"{kind} names must be a list of strings, got {names!r}")
    names = tuple(names)
    for nm in names:
        if not isinstance(nm, str) or not _NAME.match(nm):
            raise ShapeError(f"bad {kind} name {nm!r}: names must match [A-Za-z_][A-Za-z0-9_]*")
    return names


@dataclass(frozen=True, slots=True)
class AffineForm:
    """The unrolled dynamics over a horizon ``H``: for ``t = 0..H``

    .. math:: x_t = \\Phi_t x_0 + G^u_t \\mathbf{u} + G^w_t \\mathbf{w} + d_t

    with :math:`\\mathbf{u} = (u_0, \\dots, u_{H-1})` flattened time-major (``u_flat[t*n_u + i]``
    is input ``i`` at step ``t``), likewise :math:`\\mathbf{w}`. Block ``i`` of ``Gu[t]`` is
    :math:`A^{t-1-i} B` for ``i < t`` and zero otherwise; :math:`\\Phi_t = A^t`,
    :math:`d_t = \\sum_{j<t} A^j c`.

    Arrays (read-only) have shapes ``Phi (H+1, n_x, n_x)``, ``Gu (H+1, n_x, H*n_u)``,
    ``Gw (H+1, n_x, H*n_w)``, ``d (H+1, n_x)``; dtype float, or object (exact ``Fraction``
    entries) for the exact form.
    """

    H: int
    Phi: np.ndarray
    Gu: np.ndarray
    Gw: np.ndarray
    d: np.ndarray
    exact: bool


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class LinearSystem:
    """A discrete-time linear system :math:`x_{t+1} = A x_t + B u_t + C w_t + c`.

    Parameters
    ----------
    A : (n_x, n_x) matrix
    B : (n_x, n_u) matrix; ``None`` or an empty list for no inputs (``n_u = 0``)
    C : (n_x, n_w) matrix; ``None`` or an empty list for no disturbances (``n_w = 0``)
    c : (n_x,) vector, optional (default zero): a constant drift
    states, inputs, disturbances : names of the coordinates; unique across all three, valid
        identifiers. When omitted they default to ``x0, x1, ...``, ``u0, ...``, ``w0, ...``.
        When given, their counts define the expected dimensions.

    Matrices may be nested lists of int/float/Fraction/str or numpy arrays; a 1-D ``B``/``C``
    of length ``n_x`` is read as a single column. They are kept exactly (``A_exact`` etc., tuples
    of tuples of :class:`~fractions.Fraction`; floats via their shortest repr, so ``0.0133`` is
    ``133/10000``) and as read-only float arrays (``A``, ``B``, ``C``, ``c``). The object is
    immutable; equality and hashing use the exact matrices and the names.
    """

    __slots__ = ("A_exact", "B_exact", "C_exact", "c_exact", "A", "B", "C", "c",
                 "states", "inputs", "disturbances", "_cache")

    def __init__(self, A: Any, B: Any = None, C: Any = None, c: Any = None, *,
                 states: Iterable[str] | str | None = None,
                 inputs: Iterable[str] | str | None = None,
                 disturbances: Iterable[str] | str | None = None) -> None:
        s_names = _names("state", states, "x", None)
        u_names = _names("input", inputs, "u", None)
        w_names = _names("disturbance", disturbances, "w", None)

        if A is None:
            raise ShapeTypeError("A must be a square matrix, got None")
        rows = _as_rows("A", A)
        n_rows = len(rows)
        if rows and not isinstance(rows[0], list):
            raise ShapeError(f"A must be a square matrix, got a vector of length {n_rows}; "
                             "write a 1-state system as [[a]]")
        n_cols = len(rows[0]) if rows else 0
        n_x = len(s_names) if s_names is not None else n_rows
        st = count_noun(n_x, "state")
        s_desc = f": {count_noun(n_x, 'state')}" + (f" ({', '.join(s_names)})" if s_names else "")
        if (n_rows, n_cols) != (n_x, n_x):
            raise ShapeError(f"A has shape {(n_rows, n_cols)} but expected {(n_x, n_x)}"
                             + (s_desc if s_names is not None else ": A must be square"))
        if n_x == 0:
            raise ShapeError("A system needs at least one state; A is empty")
        A_ex = _matrix("A", rows, n_x, n_x, f"{st} x {st}")
        n_u = None if u_names is None else len(u_names)
        n_w = None if w_names is None else len(w_names)
        B_ex = _matrix("B", B, n_x, n_u, st + ("" if n_u is None else
                                               f" x {count_noun(n_u, 'input')}"))
        C_ex = _matrix("C", C, n_x, n_w, st + ("" if n_w is None else
                                               f" x {count_noun(n_w, 'disturbance')}"))
        n_u = len(B_ex[0])
        n_w = len(C_ex[0])
        if c is None:
            c_ex = tuple(Fraction(0) for _ in range(n_x))
        else:
            c_rows = _as_rows("c", c)
            if c_rows and isinstance(c_rows[0], list):
                if any(len(r) != 1 for r in c_rows):
                    raise ShapeError(f"c must be a vector of length {n_x}, got a matrix with "
                                     f"rows of lengths {[len(r) for r in c_rows]}")
                c_rows = [r[0] for r in c_rows]
            if len(c_rows) != n_x:
                raise ShapeError(f"c has length {len(c_rows)} but expected {n_x}: {st}")
            c_ex = tuple(exact_entry("c", f"[{i}]", v) for i, v in enumerate(c_rows))

        s_names = _names("state", s_names, "x", n_x)
        u_names = _names("input", u_names, "u", n_u)
        w_names = _names("disturbance", w_names, "w", n_w)
        seen: dict[str, str] = {}
        for kind, names in (("state", s_names), ("input", u_names),
                            ("disturbance", w_names)):
            for nm in names:
                if nm in seen:
                    raise ShapeError(f"duplicate name {nm!r}: used as {_a(seen[nm])} and as "
                                     f"{_a(kind)}; names must be unique across states, inputs and "
                                     "disturbances")
                seen[nm] = kind

        sa = object.__setattr__
        sa(self, "A_exact", A_ex)
        sa(self, "B_exact", B_ex)
        sa(self, "C_exact", C_ex)
        sa(self, "c_exact", c_ex)
        sa(self, "A", _float_array(A_ex, (n_x, n_x)))
        sa(self, "B", _float_array(B_ex, (n_x, n_u)))
        sa(self, "C", _float_array(C_ex, (n_x, n_w)))
        sa(self, "c", _float_array(c_ex, (n_x,)))
        sa(self, "states", s_names)
        sa(self, "inputs", u_names)
        sa(self, "disturbances", w_names)
        sa(self, "_cache", {})

    # ---------------------------------------------------------------- immutability, identity

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"LinearSystem is immutable; cannot set {name!r}")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"LinearSystem is immutable; cannot delete {name!r}")

    def _key(self) -> tuple:
        return (self.A_exact, self.B_exact, self.C_exact, self.c_exact, self.states,
                self.inputs, self.disturbances)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LinearSystem):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (f"LinearSystem(n_x={self.n_x}, n_u={self.n_u}, n_w={self.n_w}, "
                f"states={self.states}, inputs={self.inputs}, "
                f"disturbances={self.disturbances})")

    # ---------------------------------------------------------------- dimensions and names

    @property
    def n_x(self) -> int:
        return len(self.states)

    @property
    def n_u(self) -> int:
        return len(self.inputs)

    @property
    def n_w(self) -> int:
        return len(self.disturbances)

    @property
    def names(self) -> tuple[str, ...]:
        """All signal names: states, then inputs, then disturbances."""
        return self.states + self.inputs + self.disturbances

    def kind(self, name: str) -> str:
        """``"state"``, ``"input"`` or ``"disturbance"``; ProblemError for an unknown name."""
        if name in self.states:
            return "state"
        if name in self.inputs:
            return "input"
        if name in self.disturbances:
            return "disturbance"
        raise ProblemError(f"unknown signal {name!r}; the system has {_known(self)}")

    # ---------------------------------------------------------------- numeric unrolling

    def _x0(self, x0: Any) -> np.ndarray:
        x = np.asarray(x0, dtype=float)
        if x.ndim == 0 or x.shape[-1] != self.n_x:
            raise ShapeError(f"x0 has shape {x.shape} but expected ({self.n_x},) (or a batch "
                             f"(..., {self.n_x})): {count_noun(self.n_x, 'state')}")
        return x

    def _seq(self, name: str, V: Any, n: int, H: int | None, what: str) -> np.ndarray | None:
        if V is None:
            return None
        arr = np.asarray(V, dtype=float)
        if arr.ndim < 2 or arr.shape[-1] != n or (H is not None and arr.shape[-2] != H):
            h = "H" if H is None else str(H)
            raise ShapeError(f"{name} has shape {arr.shape} but expected ({h}, {n}) (or a batch "
                             f"(N, {h}, {n})): {count_noun(n, what)} per step")
        return arr

    def _sequences(self, U: Any, W: Any) -> tuple[np.ndarray, np.ndarray, int]:
        Ua = self._seq("U", U, self.n_u, None, "input")
        H = None if Ua is None else Ua.shape[-2]
        Wa = self._seq("W", W, self.n_w, H, "disturbance")
        if H is None and Wa is not None:
            H = Wa.shape[-2]
        if H is None:
            raise ShapeError("give U (H, n_u) or W (H, n_w) so the horizon H is known")
        if Ua is None:
            if self.n_u:
                raise ShapeError(f"U is missing: the system has {count_noun(self.n_u, 'input')}")
            Ua = np.zeros((H, 0))
        if Wa is None:
            if self.n_w:
                raise ShapeError(f"W is missing: the system has "
                                 f"{count_noun(self.n_w, 'disturbance')}")
            Wa = np.zeros((H, 0))
        return Ua, Wa, H

    def simulate(self, x0: Any, U: Any = None, W: Any = None) -> np.ndarray:
        """Roll the dynamics forward.

        Parameters
        ----------
        x0 : (n_x,) or a batch (..., n_x)
        U : (H, n_u) or a batch (N, H, n_u); may be omitted when ``n_u == 0``
        W : (H, n_w) or a batch (N, H, n_w); may be omitted when ``n_w == 0``

        Batch dimensions of ``x0``, ``U`` and ``W`` broadcast against each other (vectorized
        over the batch; a loop over the ``H`` steps). A batched run equals the per-sequence runs
        up to float rounding (BLAS may sum in another order), not necessarily bit for bit.

        Returns
        -------
        X : (..., H+1, n_x) float array, ``X[..., 0, :] = x0``.
        """
        x = self._x0(x0)
        Ua, Wa, H = self._sequences(U, W)
        batch = np.broadcast_shapes(x.shape[:-1], Ua.shape[:-2], Wa.shape[:-2])
        X = np.empty(batch + (H + 1, self.n_x))
        X[..., 0, :] = x
        At, Bt, Ct = self.A.T, self.B.T, self.C.T
        for t in range(H):
            X[..., t + 1, :] = X[..., t, :] @ At + Ua[..., t, :] @ Bt + Wa[..., t, :] @ Ct + self.c
        return X

    def trace(self, x0: Any, U: Any = None, W: Any = None) -> dict[str, np.ndarray]:
        """The run as named signals for the robustness evaluator.

        Every signal has length ``H+1`` (a leading batch shape is kept): states ``x_0..x_H``;
        inputs and disturbances ``u_0..u_{H-1}`` padded at index ``H`` by repeating
        ``u_{H-1}`` (0 when ``H == 0``). The pad only makes the arrays one length: a formula
        must never read an input or disturbance at step ``H`` (:func:`check_formula` rejects
        that, and the Problem checks it).
        """
        X = self.simulate(x0, U, W)
        Ua, Wa, H = self._sequences(U, W)
        out: dict[str, np.ndarray] = {}
        for i, nm in enumerate(self.states):
            out[nm] = X[..., i]
        for names, V in ((self.inputs, Ua), (self.disturbances, Wa)):
            for i, nm in enumerate(names):
                v = V[..., i]
                pad = v[..., -1:] if H > 0 else np.zeros(v.shape[:-1] + (1,))
                out[nm] = np.concatenate([v, pad], axis=-1)
        return out

    # ---------------------------------------------------------------- affine unrolling

    def affine(self, H: int, *, exact: bool = False) -> AffineForm:
        """The affine form of ``x_t`` in ``(x0, u_flat, w_flat)`` for ``t = 0..H`` (see
        :class:`AffineForm`); exact Fractions when ``exact``. Cached per ``(H, exact)``."""
        if isinstance(H, bool) or not isinstance(H, (int, np.integer)) or H < 0:
            raise ShapeError(f"the horizon H must be an integer >= 0, got {H!r}")
        H = int(H)
        key = (H, exact)
        if key not in self._cache:
            self._cache[key] = self._affine_exact(H) if exact else self._affine_float(H)
        return self._cache[key]

    def _affine_float(self, H: int) -> AffineForm:
        n_x, n_u, n_w = self.n_x, self.n_u, self.n_w
        Phi = np.empty((H + 1, n_x, n_x))
        Gu = np.zeros((H + 1, n_x, H * n_u))
        Gw = np.zeros((H + 1, n_x, H * n_w))
        d = np.zeros((H + 1, n_x))
        Phi[0] = np.eye(n_x)
        for t in range(H):
            Phi[t + 1] = self.A @ Phi[t]
            Gu[t + 1] = self.A @ Gu[t]
            Gu[t + 1, :, t * n_u:(t + 1) * n_u] = self.B
            Gw[t + 1] = self.A @ Gw[t]
            Gw[t + 1, :, t * n_w:(t + 1) * n_w] = self.C
            d[t + 1] = self.A @ d[t] + self.c
        return AffineForm(H, _readonly(Phi), _readonly(Gu), _readonly(Gw), _readonly(d), False)

    def _affine_exact(self, H: int) -> AffineForm:
        n_x, n_u, n_w = self.n_x, self.n_u, self.n_w
        A = self.A_exact
        zero = Fraction(0)

        def mul(M: list[list[Fraction]]) -> list[list[Fraction]]:  # A @ M
            cols = len(M[0]) if M else 0
            return [[sum((A[i][k] * M[k][j] for k in range(n_x) if A[i][k]), zero)
                     for j in range(cols)] for i in range(n_x)]

        # powers P[j] = A^j B and Q[j] = A^j C for j < H, A^t for t <= H, d_t
        P = [[list(r) for r in self.B_exact]]
        Q = [[list(r) for r in self.C_exact]]
        for _ in range(1, H):
            P.append(mul(P[-1]))
            Q.append(mul(Q[-1]))
        Phi = np.empty((H + 1, n_x, n_x), dtype=object)
        Gu = np.full((H + 1, n_x, H * n_u), zero, dtype=object)
        Gw = np.full((H + 1, n_x, H * n_w), zero, dtype=object)
        d = np.empty((H + 1, n_x), dtype=object)
        At = [[Fraction(int(i == j)) for j in range(n_x)] for i in range(n_x)]
        dt = [zero] * n_x
        for t in range(H + 1):
            Phi[t] = _obj(At)
            d[t] = _obj_vec(dt)
            for i in range(t):  # block i of step t is A^(t-1-i) B
                if n_u:
                    Gu[t, :, i * n_u:(i + 1) * n_u] = _obj(P[t - 1 - i])
                if n_w:
                    Gw[t, :, i * n_w:(i + 1) * n_w] = _obj(Q[t - 1 - i])
            if t < H:
                At = mul(At)
                dt = [sum((A[i][k] * dt[k] for k in range(n_x) if A[i][k]), zero)
                      + self.c_exact[i] for i in range(n_x)]
        return AffineForm(H, _readonly(Phi), _readonly(Gu), _readonly(Gw), _readonly(d), True)

    # ---------------------------------------------------------------- symbolic unrolling


# --------------------------------------------------------------------------- helpers


def count_noun(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def _known(system: LinearSystem) -> str:
    parts = [f"{kind}s ({', '.join(names)})" for kind, names in
             (("state", system.states), ("input", system.inputs),
              ("disturbance", system.disturbances)) if names]
    return ", ".join(parts) if parts else "no signals"


def _obj(M: Sequence[Sequence[Fraction]]) -> np.ndarray:
    a = np.empty((len(M), len(M[0]) if M else 0), dtype=object)
    for i, r in enumerate(M):
        for j, v in enumerate(r):
            a[i, j] = v
    return a


def _obj_vec(v: Sequence[Fraction]) -> np.ndarray:
    a = np.empty(len(v), dtype=object)
    for i, x in enumerate(v):
        a[i] = x
    return a


def check_formula(phi: Formula, system: LinearSystem, H: int, t: int = 0) -> dict:
    """Check that ``rho(phi, t)`` over a horizon-``H`` run of ``system`` is well defined.

    Every signal must be a coordinate of the system; states may be read at steps ``0..H``,
    inputs and disturbances only at ``0..H-1`` (``u_H`` does not exist; :meth:`LinearSystem.trace`
    pads it only for array lengths). Raises :class:`~synth.errors.ProblemError` otherwise,
    naming the unknown/offending signals, steps and the known names.

    Returns ``read_times(phi, t)`` (predicate -> absolute steps read) for reuse.
    """
    if isinstance(H, bool) or not isinstance(H, (int, np.integer)) or H < 0:
        raise ProblemError(f"the horizon H must be an integer >= 0, got {H!r}")
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or t < 0:
        raise ProblemError(f"the evaluation step t must be an integer >= 0, got {t!r}")
    reads = read_times(phi, int(t))
    known = set(system.names)
    unknown = sorted({n for p in reads for n in p.signals if n not in known})
    if unknown:
        raise ProblemError(f"the formula reads unknown signal(s) {', '.join(unknown)}; the "
                           f"system has {_known(system)}")
    for p, steps in reads.items():
        if not steps:
            continue
        last = max(steps)
        for n in p.signals:
            kind = system.kind(n)
            limit = H if kind == "state" else H - 1
            if last > limit:
                what = (f"states exist at steps 0..{H}" if kind == "state" else
                        f"{kind}s exist only at steps 0..{H - 1} (u_H is not part of the run)")
                raise ProblemError(f"the formula reads {kind} {n!r} at step {last} (from "
                                   f"t = {t}), beyond the horizon H = {H}: {what}")
    return reads


# --------------------------------------------------------------------------- exact steps

#: An exact affine expression ``c + sum_j a_j z_j`` in variables ``z_j`` (for example the
#: free disturbances of a window, flattened in time order): ``(c, {j: a_j})``.
AffineExpr = tuple[Fraction, dict[int, Fraction]]


def _exact(v) -> Fraction:
    """A number as the exact rational it is (a float at its binary value)."""
    if isinstance(v, Fraction):
        return v
    if isinstance(v, (float, np.floating)):
        return Fraction(float(v))
    return Fraction(v)


def constant(v) -> AffineExpr:
    """The number ``v`` (exactly) as an affine expression without variables."""
    return _exact(v), {}


def step_affine_exact(system: LinearSystem, x: Sequence[AffineExpr],
                      u: Sequence[AffineExpr], w: Sequence[AffineExpr]) -> list[AffineExpr]:
    """One step ``x' = A x + B u + C w + c`` in exact arithmetic, each coordinate of ``x``
    (n_x), ``u`` (n_u) and ``w`` (n_w) an :data:`AffineExpr` in the same variables: the
    affine expressions of ``x'``. (A state as an affine function of the disturbances still to
    come, as a causal strategy's feedback row reads it.)"""
    out = []
    for r in range(system.n_x):
        const, coef = system.c_exact[r], {}
        for M, vec in ((system.A_exact, x), (system.B_exact, u), (system.C_exact, w)):
            for q, (c0, cs) in enumerate(vec):
                m = M[r][q]
                if not m:
                    continue
                const += m * c0
                for j, a in cs.items():
                    coef[j] = coef.get(j, Fraction(0)) + m * a
        out.append((const, coef))
    return out


def step_exact(system: LinearSystem, x: Sequence, u: Sequence,
               w: Sequence | None = None) -> list[Fraction]:
    """The next state ``A x + B u + C w + c`` exactly (``w = 0`` when ``None``); floats are
    taken at their binary value."""
    w = [] if w is None else w  # w = 0: no term
    vecs = ((system.A_exact, [_exact(v) for v in x]), (system.B_exact, [_exact(v) for v in u]),
            (system.C_exact, [_exact(v) for v in w]))
    out = []
    for r in range(system.n_x):
        acc = system.c_exact[r]
        for M, vec in vecs:
            row = M[r]
            for q, v in enumerate(vec):
                if v and row[q]:
                    acc += row[q] * v
        out.append(acc)
    return out


__all__ += ["AffineExpr", "constant", "step_affine_exact", "step_exact"]
