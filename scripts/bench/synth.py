"""Benchmark the synthesizers: eps-cegis (default and candidate="all") vs z3-direct vs memoryless.

Run ``python -m scripts.bench.synth`` (``--quick`` for a smoke run, ``--no-write`` to leave
BENCHMARKS.md alone). Two families:

* car following (the issue's example): horizons 5, 10, 20, 30 and initial gaps from easy to
  infeasible, v = 25, vl = 20, ``G[1,H](vl >= 0) -> G[1,H](gap >= 5 & v >= 0 & v <= 40)``;
* random small linear games (:func:`random_game`, also used by
  ``tests/synth/solvers/test_open_loop.py``).

Each run has a wall-clock budget (``--timeout``, default 60 s; exceeding it counts as
"timeout"). Per method the table gives the median seconds and oracle calls, and the verdicts;
verdicts are cross-checked (eps-cegis "none" against a z3-direct "dominant" is allowed only when
the dominant controllers all have worst-case robustness < eps, which z3-direct with the same eps
decides).
"""

from __future__ import annotations

import statistics
import sys
import time
from fractions import Fraction

import numpy as np

from scripts.bench.harness import machine, parser, publish, table, timed
from scripts.bench.problems import GAPS, car_following
from synth import EpsCegisOptions, solve
from synth.problem import Problem
from synth.stl import Always, And, Eventually, Formula, Not, Or, Pred
from synth.systems import LinearSystem

# --------------------------------------------------------------------------- random games

_COEF = [Fraction(-1), Fraction(-1, 2), Fraction(0), Fraction(1, 2), Fraction(1)]


def _rat(rng, lo: int, hi: int, den: int = 2) -> Fraction:
    return Fraction(int(rng.integers(lo * den, hi * den + 1)), den)


def _random_formula(rng, states, budget: int, depth: int) -> Formula:
    """G/F/&/|/! over random predicates on the states, reading at most ``budget`` steps ahead."""
    kind = rng.integers(6) if depth > 0 else 0
    if kind == 0 or (kind in (1, 2) and budget == 0):
        name = states[int(rng.integers(len(states)))]
        op = (">=", ">", "<=", "<")[int(rng.integers(4))]
        return Pred(((name, Fraction(1) if rng.random() < .7 else Fraction(-1)),), op,
                    _rat(rng, -3, 3))
    if kind in (1, 2):
        a = int(rng.integers(0, budget + 1))
        b = int(rng.integers(a, budget + 1))
        node = Always if kind == 1 else Eventually
        return node(a, b, _random_formula(rng, states, budget - b, depth - 1))
    if kind in (3, 4):
        node = And if kind == 3 else Or
        return node(tuple(_random_formula(rng, states, budget, depth - 1) for _ in range(2)))
    return Not(_random_formula(rng, states, budget, depth - 1))


def random_game(seed: int, eps: float | None = None) -> Problem:
    """A small random linear game: 1-2 states, one input u and one disturbance w, H in 1..4,
    boxes or finite sets (each side), and a random G/F/&/|/! formula over the states whose
    top level reads from step 1 (so that it depends on the moves)."""
    rng = np.random.default_rng(seed)
    nx = int(rng.integers(1, 3))
    H = int(rng.integers(1, 5))
    states = ["x", "y"][:nx]

    def pick():
        return _COEF[int(rng.integers(len(_COEF)))]

    A = [[pick() for _ in range(nx)] for _ in range(nx)]
    B = [[pick()] for _ in range(nx)]
    C = [[pick()] for _ in range(nx)]
    B[0][0] = B[0][0] or Fraction(1)
    C[-1][0] = C[-1][0] or Fraction(1)
    x0 = [_rat(rng, -2, 2) for _ in range(nx)]

    def a_set():
        if rng.random() < 0.3:
            k = int(rng.integers(2, 4))
            return {"choices": sorted({_rat(rng, -2, 2) for _ in range(k)} | {Fraction(0)})}
        lo = _rat(rng, -2, 1)
        return [lo, lo + _rat(rng, 1, 3)]

    a = int(rng.integers(1, H + 1))
    b = int(rng.integers(a, H + 1))
    inner = _random_formula(rng, states, H - b, depth=2)
    top = (Always, Eventually)[int(rng.integers(2))](a, b, inner)
    if rng.random() < 0.3:
        top = And((top, _random_formula(rng, states, H, depth=1)))
    system = LinearSystem(A, B, C, states=states, inputs=["u"], disturbances=["w"])
    return Problem(system=system, x0=x0, bounds={"u": a_set(), "w": a_set()}, formula=top,
                   horizon=H, eps=eps if eps is not None else Fraction(1, 8))


# --------------------------------------------------------------------------- configurations

#: (label, solve keyword arguments). eps-cegis variants change one option of the default.
CONFIGS: list[tuple[str, dict]] = [
    ("eps-cegis", {}),
    ("eps-cegis candidate=all", dict(options=EpsCegisOptions(candidate="all"))),
    ("z3-direct", dict(method="z3-direct")),
    ("z3-direct eps", dict(method="z3-direct", eps="problem")),
    ("memoryless", dict(method="memoryless")),
]

HORIZONS = (5, 10, 20, 30)
SECTION = "## Synthesis (eps-cegis vs z3-direct vs memoryless)"


def run_one(problem: Problem, kw: dict, timeout: float) -> dict:
    kw = dict(kw)
    if kw.get("eps") == "problem":
        kw["eps"] = problem.eps
    res, wall = timed(solve, problem, timeout_s=timeout, **kw)
    verdict = res.verdict
    if verdict == "unknown" and ("budget" in res.reason or "time" in res.reason):
        verdict = "timeout"
    return {"verdict": verdict, "seconds": wall, "calls": res.oracle_calls,
            "robustness": res.robustness, "bound": res.oracle_call_bound}


def check_agreement(name: str, runs: dict[str, dict], eps: float) -> list[str]:
    """Disagreements of one problem's verdicts (z3-direct decides the exact question, z3-direct
    eps the eps-strengthened one)."""
    out = []
    exact = runs["z3-direct"]["verdict"]
    strong = runs["z3-direct eps"]["verdict"]
    for label, r in runs.items():
        v = r["verdict"]
        if v == "dominant" and exact == "none":
            out.append(f"{name}: {label} says dominant but z3-direct proved none")
        if v == "none" and exact == "dominant":
            if label.startswith("eps-cegis") or label == "z3-direct eps":
                if strong == "dominant":
                    out.append(f"{name}: {label} says none but a controller with worst-case "
                               f"robustness >= eps = {eps} exists (z3-direct eps)")
                elif strong != "none":
                    out.append(f"{name}: {label} says none, z3-direct dominant, and the eps "
                               f"question is undecided ({strong})")
            else:
                out.append(f"{name}: {label} says none but z3-direct found a dominant controller")
        if label.startswith("eps-cegis") and r["bound"] is not None and r["calls"] > r["bound"]:
            out.append(f"{name}: {label} made {r['calls']} oracle calls, above its bound")
    return out


def _median(xs):
    return statistics.median(xs) if xs else float("nan")


def _cell(rows: list[dict]) -> str:
    secs = _median([r["seconds"] for r in rows])
    calls = _median([r["calls"] for r in rows])
    tags = "".join({"dominant": "d", "none": "n", "unknown": "u", "timeout": "T"}[r["verdict"]]
                   for r in rows)
    return f"{secs:.3g} s / {calls:.3g} [{tags}]"


def family_table(groups: dict[str, dict[str, list[dict]]]) -> str:
    labels = [c[0] for c in CONFIGS]
    return table(("family", *labels),
                 ([g, *(_cell(per[lb]) for lb in labels)] for g, per in groups.items()))


def problems(horizons, n_random: int) -> list[tuple[str, str, Problem]]:
    """(family, name, problem): car following at each horizon and gap, then the random games."""
    out = [(f"car H={H}", f"car H={H} gap0={gap}", car_following(H, gap))
           for H in horizons for gap in GAPS]
    for seed in range(n_random):
        P = random_game(seed)
        out.append(("random (1-4 steps)", f"random #{seed} H={P.horizon}", P))
    return out


def run_all(probs, timeout: float):
    """Every configuration on every problem: the runs per family and configuration, the
    runs per problem, and the verdicts' disagreements."""
    groups: dict[str, dict[str, list[dict]]] = {}
    issues: list[str] = []
    per_problem: list[tuple[str, dict[str, dict]]] = []
    for group, name, P in probs:
        runs = {}
        for label, kw in CONFIGS:
            runs[label] = r = run_one(P, kw, timeout)
            groups.setdefault(group, {}).setdefault(label, []).append(r)
        per_problem.append((name, runs))
        issues += check_agreement(name, runs, float(P.eps))
        print(f"{name:28s} " + "  ".join(f"{lb.split()[-1].split('=')[-1][:10]}={r['verdict'][0]}"
                                         f"{r['seconds']:.2f}s/{r['calls']}"
                                         for lb, r in runs.items()), flush=True)
    return groups, per_problem, issues


def target_notes(groups, per_problem) -> list[str]:
    """The issue's targets: eps-cegis no slower than z3-direct on car following; eps-cegis
    decides where memoryless does not."""
    notes = []
    for group, per in groups.items():
        if not group.startswith("car"):
            continue
        e = _median([r["seconds"] for r in per["eps-cegis"]])
        z = _median([r["seconds"] for r in per["z3-direct"]])
        notes.append(f"{group}: eps-cegis median {e:.3g} s vs z3-direct {z:.3g} s "
                     f"({'OK' if e <= z else 'SLOWER'})")
    mem_unknown = [(n, r) for n, r in per_problem
                   if r["memoryless"]["verdict"] in ("unknown", "timeout")]
    undecided = [n for n, r in mem_unknown if r["eps-cegis"]["verdict"] in ("unknown", "timeout")]
    notes.append(f"memoryless undecided on {len(mem_unknown)} problem(s); eps-cegis (default) "
                 f"undecided on {len(undecided)} of them" + (f": {', '.join(undecided)}"
                                                             if undecided else ""))
    return notes


def section(args, groups, notes, issues, total: float) -> str:
    cmd = "python -m scripts.bench.synth" + (" --quick" if args.quick else "")
    return "\n".join([
        SECTION, "",
        f"Command: `{cmd}` (per-run budget {args.timeout:g} s; {total:.0f} s in all). "
        f"Machine: {machine()}.", "",
        "Each cell: median wall-clock seconds / median oracle calls over the family, then the "
        "verdict of each problem in order (d = dominant, n = none, u = unknown, T = timeout). "
        "Car following: v = 25, vl = 20 m/s, a, al in [-6, 3], "
        "`G[1,H](vl >= 0) -> G[1,H](gap >= 5 & v >= 0 & v <= 40)`, eps = 0.1, "
        f"gap0 in {{{', '.join(map(str, GAPS))}}} (in that order). Random: "
        f"`scripts.bench.synth.random_game(0..{args.random - 1})`, eps = 1/8. "
        "z3-direct answers the exact question, z3-direct eps the eps-strengthened one "
        "(worst-case robustness >= eps).", "",
        family_table(groups), "",
        "Targets:", "", *[f"- {n}" for n in notes], "",
        "Verdict cross-check: " + ("no disagreements." if not issues else
                                   f"{len(issues)} disagreement(s):"),
        *[f"- {i}" for i in issues], "",
    ])


def main(argv: list[str] | None = None) -> int:
    ap = parser("synth", __doc__)
    ap.add_argument("--timeout", type=float, default=60.0, help="per-run budget [s]")
    ap.add_argument("--random", type=int, default=20, help="how many random games")
    ap.add_argument("--horizons", type=int, nargs="*", default=list(HORIZONS))
    ap.add_argument("--quick", action="store_true", help="H in {5, 10}, 5 random games, 10 s")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizons, args.random, args.timeout = [5, 10], 5, 10.0
    t_start = time.perf_counter()
    groups, per_problem, issues = run_all(problems(args.horizons, args.random), args.timeout)
    notes = target_notes(groups, per_problem)
    total = time.perf_counter() - t_start
    publish(SECTION, section(args, groups, notes, issues, total), args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
