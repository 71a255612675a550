"""Benchmark: affine causal strategies on the pursuit family (issue 11).

Run as ``python -m scripts.bench.pursuit`` (``--help`` for options). The pursuit game: ``x' =
x + u`` with ``u in [-1, 1]``, ``y' = y + w`` with ``w in [-r, r]``, keep ``|x - y| <= c`` at
steps ``2..H`` from ``x = y = 0``, with ``r < c < 2r`` (no open-loop plan: ``y_2`` spreads over
``4r > 2c``; the causal ``u_k = w_{k-1}`` keeps ``|x - y| <= r``), eps = 1/40.

For each H (default 2..8) and each ``(r, c)`` pair it measures, side by side in one process:

* ``solve_affine`` (:mod:`synth.solvers.affine`): verdict, time (median of ``--repeats`` runs; the
  search *and* the exact check ``synth.exact.verify_affine`` of the returned strategy),
  whether the strategy was verified, rounds and oracle calls; and, as an ablation, the same
  without the one-step impulses among its first counterexamples;
* ``nested_query``: Z3's nested-quantifier yes/no query ``exists u_0 forall w_0 exists u_1
  ... rho >= eps`` in one formula (the same eps-strengthening; it returns no strategy);
* ``synth.solve(problem, game="reactive")``, the piecewise-constant tree synthesizer, with
  a short budget (``--reactive-timeout``, default 10 s) to show the difference.

Then the same for car following with a goal that needs reaction (:func:`car`: the platoon's
gap band over H = 6..10 steps, where no open-loop plan exists).

Targets (issue 11): a verified strategy within 1 s each, median time no slower than the
nested query, at H = 8 at least 10x faster than solve_reactive. The table is printed and
written to the section "## Reactive: affine causal strategies (pursuit family)" of
``BENCHMARKS.md`` (other sections are left alone).
"""

from __future__ import annotations

import inspect
import statistics
import time
from fractions import Fraction

from scripts.bench.harness import code_version, load_average, machine, parser, publish, table
from synth.problem import Problem
from synth.solvers.affine import solve_affine
from synth.solvers.nested import nested_query
from synth.systems import Box, LinearSystem

SECTION = "## Reactive: affine causal strategies (pursuit family)"
EPS = Fraction(1, 40)
PAIRS = ((Fraction(1, 2), Fraction(3, 4)), (Fraction(3, 5), Fraction(1)),
         (Fraction(1), Fraction(3, 2)))


def pursuit(H: int, r: Fraction, c: Fraction) -> Problem:
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    return Problem(sysm, (0, 0), {"u": Box(-1, 1), "w": Box(-r, r)},
                   f"G[2,{H}](x - y <= {c} & y - x <= {c})", H, eps=EPS)


CAR_STARTS = ((11, 20, 20), (Fraction(21, 2), 20, Fraction(41, 2)),
              (Fraction(23, 2), Fraction(41, 2), 20))  # (gap, v, vl)
CAR_EPS = Fraction(1, 20)


def car(H: int, x0) -> Problem:
    """Car following with a goal that needs reaction: the platoon's exact 5 Hz model
    (:func:`scenarios.highway.longitudinal_model`), ``a in [-6, 3]``, the lead's ``al in [-2,
    2]``, keep the gap in the band [10, 12] m at steps 1..H assuming the lead's speed stays in
    [10, 30] m/s, eps = 1/20. From H = 6 on, the lead's choices spread its position by more
    than the band (no open-loop plan; the affine solver's open-loop stage shows it)."""
    from scenarios.highway import longitudinal_model

    return Problem(longitudinal_model(5, 15), x0, {"a": Box(-6, 3), "al": Box(-2, 2)},
                   f"G[0,{H}](vl >= 10 & vl <= 30) -> G[1,{H}](gap >= 10 & gap <= 12)", H,
                   eps=CAR_EPS)


def _reactive(problem: Problem, timeout_s: float):
    """The existing tree synthesizer (its budget keyword is ``timeout`` or ``timeout_s``)."""
    from synth import solve

    kw = "timeout_s" if "timeout_s" in inspect.signature(solve).parameters else "timeout"
    t0 = time.perf_counter()
    try:
        res = solve(problem, game="reactive", eps=problem.eps, **{kw: timeout_s})
        verdict = res.verdict
    except Exception as exc:  # report it rather than lose the other rows
        verdict = f"error: {type(exc).__name__}"
    return verdict, time.perf_counter() - t0


def _side_by_side(p: Problem, repeats: int, seed: int):
    """``repeats`` interleaved runs of solve_affine and the nested query on ``p``: the last
    results and the times [s]."""
    a_times, n_times = [], []
    res = nested = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = solve_affine(p, timeout_s=60, seed=seed)
        a_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        nested = nested_query(p, p.eps, timeout_s=60)
        n_times.append(time.perf_counter() - t0)
    return res, a_times, nested, n_times


def bench_one(H: int, r: Fraction, c: Fraction, repeats: int, reactive_timeout: float,
              seed: int) -> dict:
    p = pursuit(H, r, c)
    res, a_times, nested, n_times = _side_by_side(p, repeats, seed)
    # ablation: the same search without the 2H one-step impulses among its first
    # counterexamples (synth.solvers.affine.impulses), to show what that heuristic buys
    import synth.solvers.affine as affine_mod

    abl_times, abl = [], None
    impulses = affine_mod.impulses
    affine_mod.impulses = lambda enc: []
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            abl = solve_affine(p, timeout_s=60, seed=seed)
            abl_times.append(time.perf_counter() - t0)
    finally:
        affine_mod.impulses = impulses
    row = {"H": H, "r": r, "c": c, "verdict": res.verdict, "verified": res.verified,
           "abl_s": statistics.median(abl_times), "abl_rounds": abl.iterations,
           "abl_ok": abl.verdict == "reactive" and abl.verified,
           "rounds": res.iterations, "calls": res.oracle_calls,
           "affine_s": statistics.median(a_times), "nested": nested,
           "nested_s": statistics.median(n_times)}
    if reactive_timeout > 0:
        row["reactive"], row["reactive_s"] = _reactive(p, reactive_timeout)
    return row


def bench_car(H: int, x0, repeats: int, reactive_timeout: float, seed: int) -> dict:
    p = car(H, x0)
    res, a_times, nested, n_times = _side_by_side(p, repeats, seed)
    row = {"H": H, "x0": x0, "verdict": res.verdict, "verified": res.verified,
           "open_loop_excluded": res.open_loop_excluded, "calls": res.oracle_calls,
           "affine_s": statistics.median(a_times), "nested": nested,
           "nested_s": statistics.median(n_times)}
    if reactive_timeout > 0 and H == 8:
        row["reactive"], row["reactive_s"] = _reactive(p, reactive_timeout)
    return row


CAR_HEAD = ("H", "start (gap, v, vl)", "affine verdict", "verified", "open loop excluded",
            "oracle calls", "affine time", "nested query", "nested time", "solve_reactive")


def car_cells(x: dict) -> list:
    rv = "-" if "reactive" not in x else f"{x['reactive']}, {_t(x['reactive_s'])}"
    start = ", ".join(f"{float(c):g}" for c in x["x0"])
    return [x["H"], f"({start})", x["verdict"], "yes" if x["verified"] else "no",
            x["open_loop_excluded"], x["calls"], _t(x["affine_s"]), x["nested"],
            _t(x["nested_s"]), rv]


def car_table(rows: list[dict]) -> str:
    return table(CAR_HEAD, map(car_cells, rows), "rllllrrlrl")


def car_summary(rows: list[dict]) -> list[str]:
    worst = max(rows, key=lambda x: x["affine_s"])
    ok = all(x["verdict"] == "reactive" and x["verified"] and x["open_loop_excluded"]
             for x in rows)
    med_a = statistics.median(x["affine_s"] for x in rows)
    med_n = statistics.median(x["nested_s"] for x in rows)
    out = [f"- car following, verified strategy within 1 s each: "
           f"{'met' if ok and worst['affine_s'] <= 1 else 'missed'} "
           f"({sum(x['verified'] for x in rows)}/{len(rows)} verified, every one with open "
           f"loop excluded: {ok}; slowest {_t(worst['affine_s'])} at H = {worst['H']}).",
           f"- car following, median time no slower than the nested query: "
           f"{'met' if med_a <= med_n else 'missed'} (affine {_t(med_a)}, nested query "
           f"{_t(med_n)}, ratio {med_a / med_n:.2f}x)."]
    h8 = [x for x in rows if "reactive_s" in x]
    if h8:
        ratios = [x["reactive_s"] / x["affine_s"] for x in h8]
        out.append(f"- car following at H = 8, speedup over solve_reactive >= "
                   f"{min(ratios):.0f}x ({sum(x['reactive'] == 'reactive' for x in h8)}/"
                   f"{len(h8)} answered within its budget).")
    return out


def _t(s: float) -> str:
    return f"{s * 1000:.0f} ms" if s < 1 else f"{s:.2f} s"


PURSUIT_HEAD = ("H", "r", "c", "affine verdict", "verified", "rounds", "oracle calls",
                "affine time", "without impulses: rounds, time", "nested query", "nested time",
                "solve_reactive", "reactive time")


def pursuit_cells(x: dict) -> list:
    rv = x.get("reactive", "-")
    rt = "-" if "reactive_s" not in x else (
        f"{_t(x['reactive_s'])}" + (" (budget)" if rv == "unknown" else ""))
    return [x["H"], x["r"], x["c"], x["verdict"], "yes" if x["verified"] else "no",
            x["rounds"], x["calls"], _t(x["affine_s"]),
            f"{x['abl_rounds']}, {_t(x['abl_s'])}" + ("" if x["abl_ok"] else " (not verified)"),
            x["nested"], _t(x["nested_s"]), rv, rt]


def pursuit_table(rows: list[dict]) -> str:
    return table(PURSUIT_HEAD, map(pursuit_cells, rows), "rrrllrrrrlrlr")


def summary(rows: list[dict], reactive_timeout: float) -> list[str]:
    out = []
    worst = max(rows, key=lambda x: x["affine_s"])
    all_ok = all(x["verdict"] == "reactive" and x["verified"] for x in rows)
    out.append(f"- verified strategy within 1 s each: "
               f"{'met' if all_ok and worst['affine_s'] <= 1 else 'missed'} "
               f"({sum(x['verified'] for x in rows)}/{len(rows)} verified, slowest "
               f"{_t(worst['affine_s'])} at H = {worst['H']}).")
    med_a = statistics.median(x["affine_s"] for x in rows)
    med_n = statistics.median(x["nested_s"] for x in rows)
    out.append(f"- median time no slower than the nested query: "
               f"{'met' if med_a <= med_n else 'missed'} (affine {_t(med_a)} with its exact "
               f"check, nested query {_t(med_n)}, ratio {med_a / med_n:.1f}x; the nested "
               f"query returns no strategy).")
    med_b = statistics.median(x["abl_s"] for x in rows)
    out.append(f"- without the one-step impulses among the first counterexamples (ablation): "
               f"median {_t(med_b)}, {med_b / med_n:.1f}x the nested query, slowest "
               f"{_t(max(x['abl_s'] for x in rows))}, "
               f"{sum(x['abl_rounds'] for x in rows)} rounds in all against "
               f"{sum(x['rounds'] for x in rows)} with them.")
    per_h = sorted({x["H"] for x in rows})
    for H in per_h:
        hs = [x for x in rows if x["H"] == H]
        out.append(f"  - H = {H}: median affine {_t(statistics.median(x['affine_s'] for x in hs))}"
                   f", nested {_t(statistics.median(x['nested_s'] for x in hs))}")
    h8 = [x for x in rows if x["H"] == 8 and "reactive_s" in x]
    if h8:
        ratios = [x["reactive_s"] / x["affine_s"] for x in h8]
        unk = sum(x["reactive"] != "reactive" for x in h8)
        out.append(f"- at H = 8 at least 10x faster than solve_reactive: "
                   f"{'met' if min(ratios) >= 10 else 'missed'} (speedup >= "
                   f"{min(ratios):.0f}x; solve_reactive answered {len(h8) - unk}/{len(h8)} "
                   f"within its {reactive_timeout:g} s budget, so a speedup against a "
                   f"budget-limited run is a lower bound).")
    return out


def section(rows: list[dict], args, version: str, cars: list[dict] = ()) -> str:
    cmd = "python -m scripts.bench.pursuit"
    extra = []
    if args.horizons != list(range(2, 9)):
        extra.append("--horizons " + " ".join(map(str, args.horizons)))
    if args.repeats != 3:
        extra.append(f"--repeats {args.repeats}")
    if args.car_horizons != list(range(6, 11)):
        extra.append("--car-horizons " + " ".join(map(str, args.car_horizons)))
    if args.reactive_timeout != 10:
        extra.append(f"--reactive-timeout {args.reactive_timeout:g}")
    if extra:
        cmd += " " + " ".join(extra)
    load = load_average()
    return "\n".join([
        SECTION, "",
        f"`{cmd}` -- machine: {machine()}; {version}; load average at the end {load}.", "",
        "Pursuit: `x' = x + u`, `u in [-1, 1]`, `y' = y + w`, `w in [-r, r]`, keep `|x - y| <= "
        "c` at steps 2..H, eps = 1/40 (no open-loop plan exists since c < 2r). 'affine' is "
        "`synth.solvers.affine.solve_affine` (eps-complete CEGIS over theta = (v, K) of "
        "`u_k = v_k + K_k w_<k`; the time includes the exact check `synth.exact.verify_affine` "
        f"of the strategy), median of {args.repeats} runs; 'nested query' is "
        "`synth.solvers.nested.nested_query` (Z3's `exists u_0 forall w_0 exists u_1 ... rho "
        f">= eps` in one formula, yes/no only), median of {args.repeats} runs; 'solve_reactive' is "
        f"`synth.solve(problem, game=\"reactive\")` with a {args.reactive_timeout:g} s budget, "
        "one run. 'rounds' are CEGIS rounds after the free first counterexamples (a random "
        "point, the two corners of W and the 2H one-step impulses); 'oracle calls' include "
        "the exact check and the open-loop stage (one unsat query when no plan exists).", "",
        pursuit_table(rows), "",
        *summary(rows, args.reactive_timeout), "",
        *(["Car following with a goal that needs reaction (`scripts/bench/pursuit.py: car`): "
           "the exact 5 Hz car model, keep the gap in [10, 12] m at steps 1..H against a lead "
           "with `al in [-2, 2]` assuming its speed stays in [10, 30] m/s, eps = 1/20, from "
           "three starts; the same tools and repeats (solve_reactive at H = 8 only).", "",
           car_table(cars), "", *car_summary(cars), ""] if cars else []),
    ])


def main(argv=None) -> None:
    ap = parser("pursuit", __doc__)
    ap.add_argument("--horizons", type=int, nargs="+", default=list(range(2, 9)))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reactive-timeout", type=float, default=10.0,
                    help="budget of solve_reactive per game [s]; 0 skips it")
    ap.add_argument("--car-horizons", type=int, nargs="*", default=list(range(6, 11)),
                    help="horizons of the car-following family (none: skip it)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    version = code_version()
    solve_affine(pursuit(2, *PAIRS[0]))  # warm up imports and Z3
    rows = []
    for H in args.horizons:
        for r, c in PAIRS:
            row = bench_one(H, r, c, args.repeats, args.reactive_timeout, args.seed)
            rows.append(row)
            print(pursuit_table([row]).splitlines()[-1], flush=True)
    cars = []
    for H in args.car_horizons:
        for x0 in CAR_STARTS:
            row = bench_car(H, x0, args.repeats, args.reactive_timeout, args.seed)
            cars.append(row)
            print(car_table([row]).splitlines()[-1], flush=True)
    publish(SECTION, section(rows, args, version, cars), args)


if __name__ == "__main__":
    main()
