"""Optimal eps-CEGIS against the exact optimum on random games (issue 18's figure).

Run ``python -m scripts.bench.optimal`` (``--games N``, default 60; ``--timeout S`` per run,
default 20 s; ``--no-write`` to leave BENCHMARKS.md alone). Per game, in one process and in
an order alternating from game to game:

* **eps-CEGIS** with the objective: ``synth.solve(problem, method="eps-cegis")``, optimal
  eps-CEGIS (:mod:`synth.solvers.eps_cegis`), without the worst-case robustness statistic;
* **the exact optimum** (:func:`exact_optimum`), computed without eps-CEGIS, for two
  thresholds: ``OPT_eps``, the least cost over controllers of worst-case robustness ``>= eps``,
  and ``OPT_0``, the least cost over dominant controllers (``phi`` holds for every ``w``);
* **plain Z3 exists-forall** without the objective: the eps-strengthened question ``exists u
  in U . forall w in W . rho(u, w) >= eps`` as one quantified ``z3.Solver`` query (encoding
  included in its time), the reference time.

What optimal eps-CEGIS promises (docs/design.md, "Optimal eps-CEGIS") is the sandwich
``OPT_0 <= J(u) <= OPT_eps`` for its answer ``u``, "dominant" whenever ``OPT_eps`` exists
(Lemma 2), and "none" only when it does not. All costs are exact rationals, so the stated
tolerance is 0: the cost gap ``J(u) - OPT_eps`` must be ``<= 0`` exactly, and ``J(u) - OPT_0
>= 0`` exactly.

Why this oracle. The random games (:func:`scripts.bench.problems.random_game`) have disjunctive
specs (reach, reach-avoid, nested ``G F`` / ``F G``, assume-guarantee), so the set of
eps-robust controllers is a finite union of polyhedra, not one polytope, and the linear
fragment's LP by duality (one polytope per disjunct choice) does not give the optimum in one
LP. Z3's ``Optimize`` over ``exists u . forall w`` accepts the quantified constraint but warns
that optimization with quantifiers is not supported (its answer is not guaranteed). So the
oracle eliminates the quantifier first -- Z3's ``qe2`` tactic, a complete quantifier
elimination for linear real arithmetic, an equivalence -- and then minimizes over the
quantifier-free union of polyhedra with ``Optimize`` (OptSMT, exact in linear real
arithmetic). Its answer is then proved, with queries of their own: the optimizer's ``u*``
passes :func:`synth.exact.verify` (independent encoding) and a ``forall w`` check of ``rho >=
eps``, its cost ``J(u*)`` computed by :meth:`synth.objective.Objective.evaluate` equals the
optimum, and the quantified query "is there a controller with ``forall w . rho >= eps`` and
cost ``< OPT``" is unsat (Z3's exists-forall solver, as in :mod:`synth.solvers.z3_direct`,
which is not the search's encoding of boxes, guards and counterexamples). The cost is encoded
here from the generated terms (epigraph variables), not by :mod:`synth.objective`.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import z3

from scripts.bench.harness import code_version, load_average, machine, parser, publish, table
from scripts.bench.problems import random_game
from synth import exact
from synth.objective import parse_objective
from synth.problem import Problem
from synth.smt import at_least, holds, symbolic_trace, value_of
from synth.solve import solve
from synth.solvers.eps_cegis import EpsCegisOptions
from synth.systems import Box

SECTION = "## Optimal eps-CEGIS against the exact optimum"

_WEIGHTS = [Fraction(0), Fraction(1, 2), Fraction(1), Fraction(2)]
_INPUT_WEIGHTS = [Fraction(0), Fraction(1, 10), Fraction(1, 2), Fraction(1)]
_TARGETS = [Fraction(k, 2) for k in range(-2, 3)]
_LINEAR = [Fraction(-1, 2), Fraction(-1, 4), Fraction(1, 4), Fraction(1, 2)]

# (weight or None for a linear term, {signal: coefficient}, constant)
Term = tuple[Fraction | None, dict[str, Fraction], Fraction]


# ============================================================================ the games


def random_objective(problem: Problem, seed: int) -> tuple[list[Term], str, dict]:
    """A random convex piecewise-linear objective for ``problem``: weights ``>= 0`` times
    ``abs(state - target)``, ``abs(input)``, sometimes ``abs(state - state)`` and a linear
    term of any sign, and sometimes a nominal disturbance value. Returns the terms, their
    text (written here, not by synth's printer) and the nominal mapping."""
    rng = np.random.default_rng(20_000 + seed)
    states, inputs = problem.system.states, problem.system.inputs
    terms: list[Term] = []
    for s in states:
        w = _WEIGHTS[int(rng.integers(len(_WEIGHTS)))]
        if w:
            terms.append((w, {s: Fraction(1)}, -_TARGETS[int(rng.integers(len(_TARGETS)))]))
    for u in inputs:
        w = _INPUT_WEIGHTS[int(rng.integers(len(_INPUT_WEIGHTS)))]
        if w:
            terms.append((w, {u: Fraction(1)}, Fraction(0)))
    if len(states) > 1 and rng.random() < 0.5:
        terms.append((Fraction(1, 2), {states[0]: Fraction(1), states[1]: Fraction(-1)},
                      Fraction(0)))
    if rng.random() < 0.5 or not terms:
        name = [*states, *inputs][int(rng.integers(len(states) + len(inputs)))]
        terms.append((None, {name: _LINEAR[int(rng.integers(len(_LINEAR)))]}, Fraction(0)))
    nominal = {}
    if rng.random() < 1 / 3:
        d = problem.system.disturbances[0]
        nominal[d] = problem.set_at(d, 0).hi / 2
    text = []
    for w, coefs, k in terms:
        body = " + ".join(f"({c})*{n}" for n, c in coefs.items()) + f" + ({k})"
        text.append(f"({body})" if w is None else f"{w}*abs({body})")
    return terms, " + ".join(text), nominal


def game(seed: int) -> tuple[Problem, list[Term]]:
    """``random_game(seed)`` of the random-games benchmark with :func:`random_objective`."""
    base = random_game(seed)
    terms, text, nominal = random_objective(base, seed)
    return base.replace(objective=parse_objective(text, nominal)), terms


# ============================================================================ the oracle


@dataclass
class Optimum:
    """The exact optimum of one threshold: ``status`` "optimal" (``value``, ``controls``),
    "infeasible", "infimum" (not attained: ``value`` is the infimum) or "unknown" (budget);
    ``proved`` when the answer passed the independent checks (module docstring)."""

    status: str
    value: Fraction | None = None
    controls: list[list[Fraction]] | None = None
    seconds: float = 0.0
    proved: bool | None = None


def _box(s, name: str) -> Box:
    if not isinstance(s, Box):
        raise ValueError(f"the oracle needs box sets; {name} has {s!r}")
    return s


def _encoding(problem: Problem, eps: Fraction | None, tag: str):
    """``(u, U, forall)``: input variables (H rows), their box constraints, and ``forall w
    in W . rho(u, w) >= eps`` (``eps`` None: ``phi`` holds)."""
    sysm, H = problem.system, problem.horizon
    u = [[z3.Real(f"{tag}u!{n}!{t}") for n in sysm.inputs] for t in range(H)]
    w = [[z3.Real(f"{tag}w!{n}!{t}") for n in sysm.disturbances] for t in range(H)]
    U = [c for t in range(H) for i, n in enumerate(sysm.inputs)
         for c in _bounds(u[t][i], _box(problem.set_at(n, t), n))]
    W = [c for t in range(H) for i, n in enumerate(sysm.disturbances)
         for c in _bounds(w[t][i], _box(problem.set_at(n, t), n))]
    tr = symbolic_trace(sysm, list(problem.x0), u if sysm.n_u else None,
                        w if sysm.n_w else None)
    body = holds(problem.formula, tr) if eps is None else at_least(problem.formula, tr, eps)
    flat_w = [v for row in w for v in row]
    forall = z3.ForAll(flat_w, z3.Implies(z3.And(W), body)) if flat_w else body
    return u, U, forall


def _bounds(v, s: Box) -> list:
    return [v >= z3.RealVal(str(s.lo)), v <= z3.RealVal(str(s.hi))]


def _nominal(problem: Problem) -> list[list[Fraction]]:
    """The nominal disturbances: the objective's value clipped into the step's box, else the
    box's midpoint (as synth.objective defines them; computed here)."""
    given = dict(problem.objective.nominal)
    rows = []
    for t in range(problem.horizon):
        row = []
        for n in problem.system.disturbances:
            s = _box(problem.set_at(n, t), n)
            row.append(min(max(given.get(n, (s.lo + s.hi) / 2), s.lo), s.hi))
        rows.append(row)
    return rows


def _cost(problem: Problem, terms: list[Term], u, tag: str):
    """``(J, side)``: the cost over the nominal run as a Z3 term with epigraph variables
    ``t >= |l|`` (the weights are >= 0, so a minimum has ``t = |l|``)."""
    H, states = problem.horizon, set(problem.system.states)
    tr = symbolic_trace(problem.system, list(problem.x0), u if problem.n_u else None,
                        _nominal(problem) if problem.n_w else None)
    total, side = z3.RealVal(0), []
    for k in range(H):
        for j, (w, coefs, const) in enumerate(terms):
            lin = z3.RealVal(str(const)) + z3.Sum(
                [z3.RealVal(str(c)) * (tr[n][k + 1] if n in states else tr[n][k])
                 for n, c in coefs.items()])
            if w is None:
                total = total + lin
            else:
                t = z3.Real(f"{tag}abs!{j}!{k}")
                side += [t >= lin, t >= -lin]
                total = total + z3.RealVal(str(w)) * t
    return total, side


def _has_quantifier(e) -> bool:
    seen, todo = set(), [e]
    while todo:
        x = todo.pop()
        if x.get_id() in seen:
            continue
        seen.add(x.get_id())
        if z3.is_quantifier(x):
            return True
        todo.extend(x.children())
    return False


def _rational(e) -> Fraction | None:
    e = z3.simplify(e)
    if z3.is_int_value(e):
        return Fraction(e.as_long())
    return Fraction(e.as_fraction()) if z3.is_rational_value(e) else None


def exact_optimum(problem: Problem, terms: list[Term], eps: Fraction | None,
                  timeout_s: float = 20.0, prove: bool = True) -> Optimum:
    """The least cost over controllers with ``forall w . rho >= eps`` (``eps`` None: ``phi``
    holds for every ``w``): quantifier elimination (``qe2``), then ``Optimize`` over the
    quantifier-free constraint; with ``prove``, the checks of the module docstring."""
    t0 = time.perf_counter()
    ms = max(1, int(timeout_s * 1000))
    tag = "e" if eps is not None else "z"
    u, U, forall = _encoding(problem, eps, tag)
    goal = z3.Goal()
    goal.add(forall)
    try:
        qf = z3.TryFor(z3.Then(z3.Tactic("qe2"), z3.Tactic("simplify")), ms)(goal).as_expr()
    except z3.Z3Exception:
        return Optimum("unknown", seconds=time.perf_counter() - t0)
    if _has_quantifier(qf):
        return Optimum("unknown", seconds=time.perf_counter() - t0)
    opt = z3.Optimize()
    opt.set("timeout", max(1, ms - int(1000 * (time.perf_counter() - t0))))
    cost, side = _cost(problem, terms, u, tag)
    opt.add(*U, qf, *side)
    h = opt.minimize(cost)
    r = opt.check()
    if r == z3.unsat:
        return Optimum("infeasible", seconds=time.perf_counter() - t0)
    if r != z3.sat:
        return Optimum("unknown", seconds=time.perf_counter() - t0)
    m = opt.model()
    controls = [[value_of(m, v) for v in row] for row in u]
    inf_part, value, eps_part = (_rational(x) for x in h.lower_values())
    if inf_part != 0 or value is None:
        return Optimum("unknown", seconds=time.perf_counter() - t0)
    if eps_part != 0:  # an infimum not attained (strict constraints): value + eps_part * epsilon
        return Optimum("infimum", value, controls, time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    out = Optimum("optimal", value, controls, seconds)
    if prove:
        out.proved = _prove(problem, terms, eps, out, ms)
    return out


def _prove(problem: Problem, terms: list[Term], eps: Fraction | None, opt: Optimum,
           ms: int) -> bool | None:
    """The optimizer's answer, checked by queries of their own (module docstring): None when
    a check ran out of budget."""
    if problem.objective.evaluate(problem, opt.controls) != opt.value:
        return False
    if not exact.verify(problem, opt.controls):
        return False
    if eps is not None:  # forall w . rho(u*, w) >= eps, for the optimizer's u*
        u, U, forall = _encoding(problem, eps, "p")
        s = z3.Solver()
        s.set("timeout", ms)
        s.add(*[v == z3.RealVal(str(c)) for row, crow in zip(u, opt.controls, strict=True)
                for v, c in zip(row, crow, strict=True)], z3.Not(forall))
        got = s.check()
        if got != z3.unsat:
            return None if got == z3.unknown else False
    u, U, forall = _encoding(problem, eps, "c")  # nothing cheaper
    cost, side = _cost(problem, terms, u, "c")
    s = z3.Solver()
    s.set("timeout", ms)
    s.add(*U, forall, *side, cost < z3.RealVal(str(opt.value)))
    got = s.check()
    return True if got == z3.unsat else None if got == z3.unknown else False


def plain_exists_forall(problem: Problem, timeout_s: float) -> tuple[str, float]:
    """``exists u in U . forall w in W . rho >= eps`` as one Z3 query, no objective: the
    verdict ("dominant", "none", "unknown") and the seconds, encoding included."""
    t0 = time.perf_counter()
    u, U, forall = _encoding(problem, Fraction(problem.eps), "f")
    s = z3.Solver()
    s.set("timeout", max(1, int(timeout_s * 1000)))
    s.add(*U, forall)
    r = s.check()
    verdict = "dominant" if r == z3.sat else "none" if r == z3.unsat else "unknown"
    return verdict, time.perf_counter() - t0


def run_cegis(problem: Problem, timeout_s: float):
    """Optimal eps-CEGIS on ``problem`` (plain eps-CEGIS when it has no objective): (result,
    seconds)."""
    t0 = time.perf_counter()
    r = solve(problem, method="eps-cegis", timeout_s=timeout_s,
              options=EpsCegisOptions(worst_case_robustness=False))
    return r, time.perf_counter() - t0


# ============================================================================ one game


def compare(seed: int, timeout_s: float, flip: bool = False, prove: bool = True) -> dict:
    """One game: eps-CEGIS, the two exact optima and plain Z3 (order per ``flip``); the row
    with the checks of the sandwich ``OPT_0 <= J <= OPT_eps``."""
    p, terms = game(seed)
    eps = Fraction(p.eps)
    row: dict = {"seed": seed, "H": p.horizon, "n_u": p.n_u, "n_w": p.n_w}
    jobs = [("cegis", lambda: run_cegis(p, timeout_s)),
            ("opt_eps", lambda: exact_optimum(p, terms, eps, timeout_s, prove)),
            ("opt_0", lambda: exact_optimum(p, terms, None, timeout_s, prove)),
            ("z3", lambda: plain_exists_forall(p, timeout_s)),
            ("plain", lambda: run_cegis(p.replace(objective=None), timeout_s))]
    for name, job in (jobs[::-1] if flip else jobs):
        row[name] = job()
    r, row["t_cegis"] = row.pop("cegis")
    row["verdict"] = str(r.verdict)
    row["J"] = r.objective
    row["calls"] = r.oracle_calls
    plain, row["t_plain"] = row.pop("plain")
    row["plain_verdict"] = str(plain.verdict)
    row["z3_verdict"], row["t_z3"] = row.pop("z3")
    return judge(row, p)


def judge(row: dict, p: Problem) -> dict:
    """The checks of one row: ``ok`` (the sandwich and the verdicts) and ``gap`` (``J -
    OPT_eps`` where both exist), ``above0`` (``J - OPT_0``)."""
    e, z, J, v = row["opt_eps"], row["opt_0"], row["J"], row["verdict"]
    problems = []
    if e.status == "optimal" and v != "dominant" and v != "unknown":
        problems.append("an eps-robust controller exists but eps-CEGIS said none (Lemma 2)")
    if v == "none" and e.status == "infimum":
        problems.append("none, but controllers of robustness >= eps exist")
    if v == "dominant" and z.status == "infeasible":
        problems.append("dominant where no dominant controller exists")
    if row["z3_verdict"] != "unknown" and e.status in ("optimal", "infeasible", "infimum") and \
            (row["z3_verdict"] == "dominant") != (e.status != "infeasible"):
        problems.append("the oracle and plain Z3 disagree on feasibility")
    row["gap"] = J - e.value if J is not None and e.status == "optimal" else None
    row["above0"] = J - z.value if J is not None and z.status in ("optimal", "infimum") \
        else None
    if row["gap"] is not None and row["gap"] > 0:
        problems.append(f"J - OPT_eps = {row['gap']} > 0")
    if row["above0"] is not None and row["above0"] < 0:
        problems.append(f"J - OPT_0 = {row['above0']} < 0 (cheaper than every dominant one)")
    for o in (e, z):
        if o.proved is False:
            problems.append("an oracle answer failed its own proof")
    row["problems"] = problems
    row["agree"] = not problems
    return row


# ============================================================================ the report


def _q(xs, p):
    return float(np.quantile(xs, p)) if xs else float("nan")


def _ms(xs) -> str:
    return f"{1000 * statistics.median(xs):.0f} / {1000 * _q(xs, 0.95):.0f}" if xs else "-"


def _f(x: Fraction | None) -> str:
    return "-" if x is None else f"{float(x):.4g}" if x != 0 else "0"


def size_rows(rows: list[dict]) -> list[list]:
    out = []
    for H in sorted({r["H"] for r in rows}):
        rs = [r for r in rows if r["H"] == H]
        gaps = [r["gap"] for r in rs if r["gap"] is not None]
        above = [r["above0"] for r in rs if r["above0"] is not None]
        verdicts = {}
        for r in rs:
            k = f"{r['verdict'][0]}/{r['opt_eps'].status[0]}/{r['z3_verdict'][0]}"
            verdicts[k] = verdicts.get(k, 0) + 1
        proved = sum(o.proved is True for r in rs for o in (r["opt_eps"], r["opt_0"]))
        optimal = sum(o.status == "optimal" for r in rs for o in (r["opt_eps"], r["opt_0"]))
        out.append([
            H, len(rs), ", ".join(f"{k} {v}" for k, v in sorted(verdicts.items())),
            f"{sum(r['agree'] for r in rs)}/{len(rs)}",
            f"{sum(g <= 0 for g in gaps)}/{len(gaps)}",
            _f(max(gaps)) if gaps else "-",
            f"{sum(g == 0 for g in gaps)}/{len(gaps)}",
            _f(max(above)) if above else "-",
            f"{proved}/{optimal}",
            _ms([r["t_cegis"] for r in rs]), _ms([r["opt_eps"].seconds for r in rs]),
            _ms([r["t_plain"] for r in rs]), _ms([r["t_z3"] for r in rs]),
            f"{statistics.median(r['t_cegis'] / r['t_z3'] for r in rs):.2f}x",
        ])
    return out


HEAD = ("H", "games", "verdicts cegis/OPT_eps/Z3", "all checks pass", "J <= OPT_eps",
        "max J - OPT_eps", "J = OPT_eps", "max J - OPT_0", "oracle optima proved",
        "eps-CEGIS median / p95 [ms]", "oracle (OPT_eps) median / p95 [ms]",
        "eps-CEGIS without objective median / p95 [ms]",
        "plain Z3 exists-forall median / p95 [ms]", "median eps-CEGIS / plain Z3")


def report(rows: list[dict], args, total: float, cmd: str, load: str, load_end: str) -> str:
    t_c = [r["t_cegis"] for r in rows]
    t_z = [r["t_z3"] for r in rows]
    t_p = [r["t_plain"] for r in rows]
    bad = [r for r in rows if not r["agree"]]
    slow = sorted(rows, key=lambda r: r["t_cegis"], reverse=True)[:3]
    lines = [
        SECTION, "",
        f"Command: `{cmd}` ({total:.0f} s in all); {code_version()}. Machine: {machine()} "
        "(machine kind `python`: 2 cores, 24 GiB, shared); load average (1 / 5 / 15 min) "
        f"{load} at the start, {load_end} at the end.", "",
        f"{len(rows)} random games `scripts.bench.problems.random_game(0..{args.games - 1})` (the "
        "random-games benchmark's generator: 2-3 states, 1-2 inputs and disturbances, H = "
        "3..6, box sets, safety / reach / reach-avoid / nested / assume-guarantee), each with "
        "a random convex piecewise-linear objective (`scripts.bench.optimal.random_objective`:"
        " weights >= 0 times `abs(state - target)`, `abs(input)`, `abs(x - y)`, a linear term "
        "of either sign, a third with a nominal disturbance). Per game, in one process, in "
        "alternating order, each with a "
        f"{args.timeout:g} s budget: optimal eps-CEGIS (`synth.solve(..., method=\"eps-cegis\")`,"
        " no worst-case robustness statistic), and for reference the same without the "
        "objective; the exact optima `OPT_eps` (worst-case "
        "robustness >= eps) and `OPT_0` (dominant), by Z3's quantifier elimination `qe2` and "
        "`Optimize` over the quantifier-free union of polyhedra, each proved afterwards (its "
        "`u*` passes `synth.exact.verify` and a forall-w check of rho >= eps, `Objective."
        "evaluate(u*)` equals it, and \"a controller with cost < OPT\" is unsat in Z3's "
        "exists-forall solver); plain Z3 exists-forall, the eps-strengthened question as one "
        "`z3.Solver` query without objective, encoding included (module docstring: why this "
        "oracle). The oracle's time is the elimination and the optimization of `OPT_eps`, "
        "its proofs not included.", "",
        "The guarantee is the sandwich `OPT_0 <= J <= OPT_eps` for the returned cost `J`, "
        "\"dominant\" whenever `OPT_eps` exists, \"none\" only when it does not. All costs are "
        "exact rationals: the tolerance is **0** (the cost gap `J - OPT_eps` must be <= 0 "
        "exactly). Verdicts are first letters: eps-CEGIS d(ominant)/n(one)/u(nknown), "
        "`OPT_eps` o(ptimal)/i(nfeasible)/u(nknown), plain Z3 d/n/u. Times are median / p95.",
        "",
        table(HEAD, size_rows(rows), "r" * len(HEAD)), "",
        f"In all: {len(rows) - len(bad)}/{len(rows)} games pass every check; eps-CEGIS "
        f"{_ms(t_c)} ms, plain Z3 exists-forall {_ms(t_z)} ms (median / p95); median of the "
        f"per-game ratio eps-CEGIS / plain Z3: "
        f"{statistics.median(c / z for c, z in zip(t_c, t_z, strict=True)):.2f}x; "
        f"eps-CEGIS without the objective {_ms(t_p)} ms (median of optimal / plain eps-CEGIS "
        f"per game {statistics.median(c / q for c, q in zip(t_c, t_p, strict=True)):.2f}x). "
        "The slowest optimal eps-CEGIS runs: " + "; ".join(
            f"#{r['seed']} (H = {r['H']}, n_u = {r['n_u']}) {r['t_cegis']:.2f} s, {r['calls']} "
            f"oracle calls, against {r['opt_eps'].seconds:.2f} s for the oracle and "
            f"{r['t_z3']:.2f} s for plain Z3" for r in slow) + ". "
        "`J = OPT_eps` counts the games where the answer costs exactly `OPT_eps`; where it "
        "costs less, eps-CEGIS returned a dominant controller whose margin is below eps "
        "(allowed: it is no worse than the best eps-robust one, and no better than the best "
        "dominant one).",
    ]
    if bad:
        lines += ["", "Failed checks: " + "; ".join(
            f"#{r['seed']} ({', '.join(r['problems'])})" for r in bad) + "."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = parser("optimal", __doc__)
    ap.add_argument("--games", type=int, default=60, help="how many random games")
    ap.add_argument("--timeout", type=float, default=20.0, help="per-run budget [s]")
    ap.add_argument("--no-prove", action="store_true",
                    help="skip the oracle's proofs of its optima (faster)")
    args = ap.parse_args(argv)
    load = load_average()
    t_start = time.perf_counter()
    rows = []
    for seed in range(args.games):
        r = compare(seed, args.timeout, flip=bool(seed % 2), prove=not args.no_prove)
        rows.append(r)
        print(f"#{seed:3d} H={r['H']} {r['verdict']:8s} J={_f(r['J']):>9s} "
              f"OPT_eps={r['opt_eps'].status:10s} {_f(r['opt_eps'].value):>9s} "
              f"OPT_0={r['opt_0'].status:10s} {_f(r['opt_0'].value):>9s} "
              f"cegis {r['t_cegis']:6.3f} s  oracle {r['opt_eps'].seconds:6.3f} s  "
              f"z3 {r['z3_verdict'][0]} {r['t_z3']:6.3f} s  "
              f"{'ok' if r['agree'] else r['problems']}", flush=True)
    total = time.perf_counter() - t_start
    cmd = "python -m scripts.bench.optimal" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:]))
    publish(SECTION, report(rows, args, total, cmd, load, load_average()), args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
