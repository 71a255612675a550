"""Input limits and checks shared by the synthesis layer's entry points.

Everything a user hands to rhsim (a problem file, a ``Problem``, the arguments of
:func:`synth.solve`) is checked here *before* any work starts, so that bad input ends in a
typed error -- a :class:`~synth.errors.ProblemError` or :class:`~synth.errors.InputError`,
both ``ValueError`` (the ``...TypeError`` variants for wrong types are also ``TypeError``) --
that names the key or argument at fault, never in a traceback, a hang or a huge allocation.

The limits, and why:

* ``MAX_HORIZON`` = 200 steps. The encodings grow with H: the exact (Fraction) affine form
  and Lipschitz bounds are O(H^2) work done before the first oracle call, so before a
  timeout can act (measured on the 3-state car: ~2 s at H = 200, ~100 s at H = 1000). The
  problem files and the receding-horizon loop use 5-40. ``MAX_EXACT_WORK`` bounds that
  work's estimate for systems with more states, inputs or predicates.
* ``MAX_WINDOW`` = 10**6 steps for a temporal window in formula text: a window is walked (or
  slid over a trace) step by step, so it must fit in memory and time. In a problem the
  windows must in any case end within the horizon.
* ``MAX_MAGNITUDE`` = 1e9 for every number of a problem (matrix entries, x0, bounds, formula
  coefficients and constants, eps) and ``MIN_EPS`` = 1e-6: the exact arithmetic carries any
  rational, but the float side (robustness, box radii, the 1e-9 relative safety margin of
  :meth:`synth.arena.Arena.radius`) has 15-16 significant digits, and 1e9 / 1e-6 = 1e15 is
  what a float64 can still resolve.
* ``MAX_STATE`` = 1e100: a float bound on every state over the horizon (from x0 and the
  largest inputs and disturbances); an unstable system that leaves it would overflow the
  float robustness and the Lipschitz bounds.
* ``MAX_FORMULA_CHARS`` = 10000 characters of formula (or objective) text: parsing runs
  before any budget exists (a problem is built, then solved), at about 10-25 us a character
  in the worst shapes (``G[..](..) &`` chains that backtrack at each parenthesis), so 10000
  characters parse within ~0.3 s (0.8 s on a loaded 2-core box); a 400 kB formula took
  12 s. Formulas written by hand are far shorter; generated ones should be built as ASTs
  (``synth.stl``), which skip parsing.
* ``MAX_READS`` = 10000 predicate instances (a predicate at one step) in a problem's
  formula: the Z3 encodings are built before the solver's clock can stop them, at about
  1 ms an instance (a 10000-character conjunction over 10 steps, 8910 instances, took 7 s
  with a 2 s budget); the bundled scenarios' windows read at most 936 (cut-in, H = 100,
  15 Hz).
* ``MAX_TIMEOUT`` about 49 days: Z3 takes its timeout as an unsigned 32-bit count of ms.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from fractions import Fraction
from numbers import Real
from typing import Any

import numpy as np

from .errors import InputError, InputTypeError, ProblemError, ProblemTypeError

MAX_HORIZON = 200
MAX_EXACT_WORK = 4 * 10**6
MAX_WINDOW = 10**6
MAX_MAGNITUDE = 1e9
MIN_EPS = 1e-6
MAX_STATE = 1e100
MAX_TIMEOUT = (2**32 - 1) / 1000.0
MAX_FILE_BYTES = 1 << 20
MAX_FORMULA_CHARS = 10_000
MAX_READS = 10_000
MAX_AFFINE_BYTES = 1 << 30  # the float affine form (H+1) x n_x x (n_x + H (n_u + n_w))

__all__ = [
    "MAX_AFFINE_BYTES", "MAX_EXACT_WORK", "MAX_FILE_BYTES", "MAX_FORMULA_CHARS", "MAX_HORIZON",
    "MAX_READS",
    "MAX_MAGNITUDE",
    "MAX_STATE", "MAX_TIMEOUT", "MAX_WINDOW", "MIN_EPS", "check_eps", "check_file_number",
    "check_horizon", "check_problem", "check_solve_args", "check_timeout", "is_int", "is_number",
    "check_objective", "check_objective_table", "last_reads", "read_text_file",
]


def is_int(x: Any) -> bool:
    """An integer (Python or numpy), not a bool."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def is_number(x: Any) -> bool:
    """A real number (Python, Fraction or numpy), not a bool and not a string."""
    return isinstance(x, (Real, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


# --------------------------------------------------------------------------- files


def read_text_file(path, what: str = "file", limit: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of ``path``, refusing non-regular files, files over ``limit`` bytes and
    bytes that are not UTF-8 (a :class:`ProblemError` naming the file)."""
    import stat
    from pathlib import Path

    p = Path(path)
    src = str(p)
    try:
        if not p.exists():
            raise ProblemError("no such file", src)
        if p.is_dir():
            raise ProblemError(f"is a directory, expected a {what}", src)
        mode = p.stat().st_mode
        if stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode):  # reading would wait for a writer
            kind = "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a socket"
            raise ProblemError(f"is {kind}, expected a {what} (a regular file)", src)
        with p.open("rb") as fh:  # a device such as /dev/zero is read only up to the limit
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ProblemError(f"cannot read the {what}: {exc.strerror or exc}", src) from None
    if len(data) > limit:
        raise ProblemError(f"larger than {limit} bytes, too large for a {what}", src)
    if b"\x00" in data:
        raise ProblemError(f"a binary file (it holds NUL bytes), expected a {what} in UTF-8 text",
                           src)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProblemError(f"not UTF-8 text (byte {exc.start}), expected a {what}", src) from None


def check_file_number(x: Any, src, key: str, *, where: str = "") -> None:
    """A number read from a file: an int or float, not a bool or a string, finite, and at
    most ``MAX_MAGNITUDE`` in size. ``where`` (e.g. ``A[0][1]``) prefixes the message."""
    pre = f"{where} " if where else ""
    if not is_number(x):
        raise ProblemTypeError(f"{pre}is not a finite number: expected a number, got "
                               f"{_tname(x)} {x!r}"
                               + (" (write numbers without quotes)" if isinstance(x, str) else ""),
                               src, key)
    _magnitude(x, src, key, pre)


def check_file_matrix(M: Any, src, key: str) -> None:
    """A matrix or vector from a file: nested lists of numbers (see :func:`check_file_number`)."""
    if isinstance(M, np.ndarray):
        M = M.tolist()
    if not isinstance(M, (list, tuple)):
        raise ProblemTypeError(f"expected a list of rows of numbers, got {_tname(M)}", src, key)
    for i, row in enumerate(M):
        name = key.rpartition(".")[2]
        if isinstance(row, (list, tuple)):
            for j, v in enumerate(row):
                check_file_number(v, src, key, where=f"{name}[{i}][{j}]")
        else:
            check_file_number(row, src, key, where=f"{name}[{i}]")


def _tname(x: Any) -> str:
    return {str: "the string", bool: "the bool", dict: "a table", list: "a list"}.get(
        type(x), f"a {type(x).__name__}")


def _value_and_type(x: Any) -> str:
    """``3 (an integer)``, ``['a'] (a list)``, ``{...} (a table)``: a wrong value, named."""
    kind = {bool: "a boolean", int: "an integer", float: "a float", list: "a list",
            dict: "a table"}.get(type(x), f"a {type(x).__name__}")
    text = repr(x) if len(repr(x)) <= 40 else repr(x)[:37] + "..."
    return f"{text} ({kind})"


def _magnitude(x: Any, src, key: str, pre: str = "") -> None:
    try:
        xf = float(x)
    except OverflowError:
        xf = math.inf
    if not math.isfinite(xf) and not isinstance(x, Fraction):
        raise ProblemError(f"{pre}expected a finite number, got {x!r}", src, key)
    if not math.isfinite(xf) or abs(xf) > MAX_MAGNITUDE:
        shown = f"{xf:g}" if math.isfinite(xf) else "a number"
        raise ProblemError(f"{pre}{shown} is too large: numbers must be at most "
                           f"{MAX_MAGNITUDE:g} in size (the limit float arithmetic can resolve "
                           "next to eps)", src, key)


# --------------------------------------------------------------------------- scalars


def check_horizon(H: Any, src=None, key: str = "spec.horizon", limit: int = MAX_HORIZON) -> int:
    """H as an int in 1..limit (numpy integers accepted)."""
    if not is_int(H):
        raise ProblemTypeError(f"horizon must be an integer >= 1, got {_tname(H)} {H!r}", src, key)
    H = int(H)
    if H < 1:
        raise ProblemError(f"horizon must be an integer >= 1, got {H}", src, key)
    if H > limit:
        raise ProblemError(f"horizon {H} is over the limit of {limit} steps (the encodings "
                           "grow with H and would not fit in memory and time)", src, key)
    return H


def check_eps(eps: Any, src=None, key: str = "synth.eps", err=ProblemError) -> Fraction:
    """eps as a Fraction in [MIN_EPS, MAX_MAGNITUDE]."""
    from .stl import to_fraction

    terr = ProblemTypeError if err is ProblemError else InputTypeError
    if isinstance(eps, str) and err is ProblemError and src is not None:
        raise terr(f"eps must be a number, got the string {eps!r}", src, key)
    if not (is_number(eps) or isinstance(eps, str)):
        raise _mk(terr, f"eps must be a number, got {_tname(eps)} {eps!r}", src, key)
    try:
        e = to_fraction(eps)
    except (ValueError, TypeError) as exc:
        raise _mk(err, f"eps must be a finite number > 0: {exc}", src, key) from None
    if e <= 0:
        raise _mk(err, f"eps must be > 0, got {eps}", src, key)
    if e < Fraction(MIN_EPS) or e > Fraction(MAX_MAGNITUDE):
        raise _mk(err, f"eps {eps} is out of range: eps must be in [{MIN_EPS:g}, "
                       f"{MAX_MAGNITUDE:g}] (float arithmetic resolves no finer margins)",
                  src, key)
    return e


def check_timeout(timeout: Any, src=None, key: str = "timeout", err=InputError) -> float | None:
    """None, or seconds: a finite number in (0, MAX_TIMEOUT]."""
    if timeout is None:
        return None
    terr = ProblemTypeError if err is ProblemError else InputTypeError
    if not is_number(timeout):
        raise _mk(terr, f"timeout must be a number of seconds > 0, got {_tname(timeout)} "
                        f"{timeout!r}", src, key)
    t = float(timeout)
    if not math.isfinite(t) or t <= 0 or t > MAX_TIMEOUT:
        raise _mk(err, f"timeout must be > 0 seconds and finite (at most {MAX_TIMEOUT:.0f}, "
                       f"Z3's limit), got {timeout!r}", src, key)
    return t


def _mk(cls, message: str, src, key: str):
    if issubclass(cls, ProblemError):
        return cls(message, src, key)
    return cls(f"{key}: {message}" if key and not message.startswith(key) else message)


# --------------------------------------------------------------------------- problems


def last_reads(phi) -> dict:
    """For each predicate, the last absolute step at which ``rho(phi, 0)`` reads it
    (:func:`synth.stl.last_reads`)."""
    from .stl import last_reads as last

    return last(phi, 0)


def check_problem(problem) -> None:
    """The limits of a :class:`~synth.problem.Problem` that its own checks do not cover:
    magnitudes, windows within the horizon (checked before any step is walked), and a state
    bound and memory estimate that the float arithmetic and the encodings can carry."""
    from .stl import horizon, predicates

    src, H, sysm = problem.source, problem.horizon, problem.system
    for name, M in (("A", sysm.A_exact), ("B", sysm.B_exact), ("C", sysm.C_exact)):
        for i, row in enumerate(M):
            for j, v in enumerate(row):
                _magnitude(v, src, f"system.{name}", f"{name}[{i}][{j}] = ")
    for i, v in enumerate(sysm.c_exact):
        _magnitude(v, src, "system.c", f"c[{i}] = ")
    for i, v in enumerate(problem.x0):
        _magnitude(v, src, "system.x0", f"x0[{i}] = ")
    for n, s in problem.bounds.items():
        for v in (s.lo, s.hi):
            _magnitude(v, src, f"bounds.{n}")
    for p in set(predicates(problem.formula)):
        for _name, c in p.terms:
            _magnitude(c, src, "spec.formula")
        _magnitude(p.const, src, "spec.formula")
    # stl.horizon: the last step the semantics reads (U[a,b] reads its left side only up to
    # b - 1), and a window's whole length even over a constant (no step is walked past H)
    h = horizon(problem.formula)
    if h > H:
        raise ProblemError(f"the formula's windows reach step {h}, past the horizon {H} "
                           f"(increase spec.horizon, at most {MAX_HORIZON}, or shorten the "
                           "formula's windows)", src, "spec.formula")
    n_x, n_uw = len(sysm.states), len(sysm.inputs) + len(sysm.disturbances)
    need = 8 * (H + 1) * n_x * (n_x + H * n_uw + 1)
    if need > MAX_AFFINE_BYTES:
        raise ProblemError(f"too large: {n_x} states and {n_uw} inputs and disturbances over "
                           f"{H} steps need about {need / 2**30:.1f} GiB for the encodings "
                           f"(limit {MAX_AFFINE_BYTES / 2**30:.0f} GiB)", src, "spec.horizon")
    reads = last_reads(problem.formula)
    work = sum(t + 1 for t in reads.values()) * H * max(1, n_uw) * n_x
    if work > MAX_EXACT_WORK:
        raise ProblemError(f"too large: the exact Lipschitz bounds of {len(reads)} predicates "
                           f"over {H} steps of {n_x} states would take about {work:.2g} exact "
                           f"operations (limit {MAX_EXACT_WORK:.0g}), before any timeout could "
                           "stop them; shorten the horizon or the formula", src, "spec.horizon")
    from .stl import read_times

    instances = sum(len(ts) for ts in read_times(problem.formula).values())
    if instances > MAX_READS:
        raise ProblemError(f"too large: the formula reads {instances} predicate instances (a "
                           f"predicate at one step) over {H} steps, more than {MAX_READS}; "
                           "the encodings would take about 1 ms each before any timeout could "
                           "stop them; shorten the horizon or the formula", src, "spec.formula")
    _check_growth(problem)


def check_data(problem) -> None:
    """The part of :func:`check_problem` that reads ``x0``: its magnitudes and the states'
    growth bound (:meth:`synth.problem.Problem.with_data` checks only these again)."""
    for i, v in enumerate(problem.x0):
        _magnitude(v, problem.source, "system.x0", f"x0[{i}] = ")
    _check_growth(problem)


def _check_growth(problem) -> None:
    sysm, H = problem.system, problem.horizon
    absP, acc = _growth_parts(sysm, H, tuple(
        max(abs(float(problem.bounds[n].lo)), abs(float(problem.bounds[n].hi)))
        for n in (*sysm.inputs, *sysm.disturbances)))
    x = np.abs(np.array([float(v) for v in problem.x0]))
    with np.errstate(over="ignore", invalid="ignore"):
        # x_t = A^t x0 + sum_{j<t} A^j (B u + C w + c): bounded elementwise by
        # |A^t| |x0| + sum_{j<t} |A^j| drive
        bounds = np.max(absP @ x + acc, axis=1) if H else np.zeros(0)
    for t, bound in enumerate(bounds, start=1):
        if not math.isfinite(bound) or bound > MAX_STATE:
            raise ProblemError(
                f"the states can grow past {MAX_STATE:g} by step {t} (from x0 and the largest "
                f"inputs and disturbances): too large for float arithmetic; scale the system "
                f"or shorten the horizon", problem.source, "system.A")


_GROWTH: dict = {}


def _growth_parts(sysm, H: int, maxima: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``|A^t|`` for ``t = 1..H`` and ``sum_{j<t} |A^j| drive`` (the part of the growth bound
    that does not depend on ``x0``), kept per (system, horizon, the sets' magnitudes): a
    loop's windows share them."""
    key = (sysm, H, maxima)
    got = _GROWTH.get(key)
    if got is not None:
        return got
    n_u = len(sysm.inputs)
    with np.errstate(over="ignore", invalid="ignore"):
        B = np.abs(np.asarray(sysm.B, float)).reshape(len(sysm.states), -1)
        C = np.abs(np.asarray(sysm.C, float)).reshape(len(sysm.states), -1)
        c = np.abs(np.asarray(sysm.c, float))
        umax, wmax = np.array(maxima[:n_u]), np.array(maxima[n_u:])
        drive = c + (B @ umax if umax.size else 0) + (C @ wmax if wmax.size else 0)
        Af = np.asarray(sysm.A, float)
        n = len(sysm.states)
        P = np.eye(n)
        acc = np.zeros(n)
        absP, accs = np.zeros((H, n, n)), np.zeros((H, n))
        for t in range(H):
            acc = acc + np.abs(P) @ drive
            P = Af @ P
            absP[t], accs[t] = np.abs(P), acc
    if len(_GROWTH) > 64:
        _GROWTH.clear()
    got = _GROWTH[key] = (absP, accs)
    return got

# --------------------------------------------------------------------------- solve


#: Seeds go to numpy's default_rng and Z3, which take non-negative integers.
MAX_SEED = 2**32 - 1


def check_solve_args(*, method, game, eps, timeout_s, seed, methods, games) -> None:
    """The arguments of :func:`synth.solve`, checked before anything is encoded (each
    solver's options check themselves when they are made; the caller checks that ``problem``
    is a :class:`~synth.problem.Problem`: this module sits below it)."""
    for name, val, known in (("method", method, methods), ("game", game, games)):
        if not isinstance(val, str) or val not in known:
            raise InputError(f"unknown {name} {val!r}; expected one of {', '.join(known)}")
    if eps is not None:
        check_eps(eps, key="eps", err=InputError)
    check_timeout(timeout_s, key="timeout_s")
    if not is_int(seed):
        raise InputTypeError(f"seed must be an integer, got {_tname(seed)}")
    if not 0 <= seed <= MAX_SEED:
        raise InputError(f"seed must be an integer in 0..{MAX_SEED}, got {seed}")


def check_options_int(name: str, v: Any) -> None:
    """An integer option that must be >= 1."""
    if not is_int(v):
        raise InputTypeError(f"{name} must be an integer >= 1, got {_tname(v)} {v!r}")
    if v < 1:
        raise InputError(f"{name} must be an integer >= 1, got {v}")


def check_options_seq(name: str, v: Any) -> None:
    """An option holding a sequence of arrays."""
    if not isinstance(v, (Sequence, np.ndarray)):
        raise InputTypeError(f"{name} must be a sequence of arrays, got {_tname(v)}")


def check_mapping(data: Any, src, what: str = "a problem") -> Mapping:
    if not isinstance(data, Mapping):
        raise ProblemTypeError(f"{what} must be a table (a mapping of sections), got "
                               f"{_tname(data)}", src)
    return data


# --------------------------------------------------------------------------- objectives


def check_objective_table(table: Any, src) -> None:
    """A problem file's ``[objective]``: ``minimize`` (text) and optionally ``nominal`` (a
    table disturbance -> number); nothing else."""
    if not isinstance(table, Mapping):
        raise ProblemTypeError(f"[objective] must be a table with minimize = \"...\", got "
                               f"{_tname(table)}", src, "objective")
    extra = sorted(set(table) - {"minimize", "nominal"})
    if extra:
        raise ProblemError(f"unknown key(s) {', '.join(extra)}; expected minimize and "
                           "optionally nominal", src, f"objective.{extra[0]}")
    if "minimize" not in table:
        raise ProblemError("missing key 'minimize': expected minimize = \"...\", for example "
                           "minimize = \"abs(v - 25) + 0.1*abs(a)\"", src, "objective.minimize")
    if not isinstance(table["minimize"], str):
        raise ProblemTypeError("minimize must be text such as \"abs(v - 25) + 0.1*abs(a)\", "
                               f"got {_value_and_type(table['minimize'])}",
                               src, "objective.minimize")
    nominal = table.get("nominal", {})
    if not isinstance(nominal, Mapping):
        raise ProblemTypeError(f"nominal must be a table such as {{ al = 0 }}, got "
                               f"{_tname(nominal)}", src, "objective.nominal")
    for name, v in nominal.items():
        check_file_number(v, src, "objective.nominal", where=f"nominal {name}")


def check_objective(obj, bounds: Mapping, src) -> None:
    """The objective's numbers at most ``MAX_MAGNITUDE`` in size, as every number of a
    problem, and each nominal value within its disturbance's bounds (the hull of a finite
    set): a nominal disturbance is one the environment may play."""
    forms = [obj.linear, *(lin for _, lin in obj.abs_terms)]
    for lin in forms:
        for _, c in lin.terms:
            _magnitude(c, src, "objective", "a coefficient ")
        _magnitude(lin.const, src, "objective", "a constant ")
    for w, _ in obj.abs_terms:
        _magnitude(w, src, "objective", "an abs(...) weight ")
    for name, v in obj.nominal:
        s = bounds[name]
        if not s.lo <= v <= s.hi:
            raise ProblemError(f"nominal {name} = {float(v):g} is outside the bounds of {name}, "
                               f"[{float(s.lo):g}, {float(s.hi):g}]: expected a value the "
                               "disturbance can take", src, "objective.nominal")
