"""Benchmark: recursive feasibility in closed loop -- fallback steps in model-exact worlds.

Run as ``python -m scripts.bench.feasibility`` (``--help`` for options). For the scenarios
``follow`` and ``stop-and-go``, every adversary, the horizons H = 5, 10, 20 at 5 Hz and H = 10
at 10 Hz, it runs one episode in the model-exact world (``plant = "model"``: the plant is the
controller's linear model, see :mod:`scenarios.model_world`) from the scenario's feasible
start, and counts the steps by verdict. The recursive-feasibility claim of :mod:`mpc.loop`
(with the driving terminal set's invariance, :mod:`scenarios.library`) says a certified step
makes the next one certifiable, so the expected number of fallback steps is zero everywhere.
Each run is also audited (``rhsim audit``'s check on the recorded certificates).

The premise of that claim -- the terminal set's invariance under the safe action -- is
decided for each (scenario, rate) by :func:`scenarios.terminal.prove_terminal_invariant`
(Z3 over the whole set) and reported with the table.

The table is printed and written to the section "## Closed loop: recursive feasibility" of
``BENCHMARKS.md`` (``--plant highway``: "... in highway", the same runs in the simulator,
which matches the model to ~1e-13; other sections are left alone).

``--compare-terminals`` instead runs the terminal sets of :class:`scenarios.specs.GapSpec`
(``terminal_set = "tail"``, ``"tail:K"``, ``"linear"``) side by side (H = 10 and 5 at 5 Hz,
H = 10 at 10 Hz)
in the model-exact world: each set's proof, its window length (H + look-ahead), per-step
latency, mean speed, minimum gap and fallback steps; section "## Terminal sets: look-ahead
against conservatism".
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from mpc.loop import window_problem  # noqa: E402
from scenarios.episode import adversary_names, run_episode  # noqa: E402
from scenarios.library import get_scenario  # noqa: E402
from scenarios.terminal import prove_terminal_invariant  # noqa: E402
from scripts.audit import audit_run  # noqa: E402
from scripts.bench.harness import (  # noqa: E402
    code_version,
    load_average,
    machine,
    parser,
    publish,
    table,
    timed,
)
from synth.exact import certify  # noqa: E402
from synth.linear import certify_linear  # noqa: E402

SECTION = "## Closed loop: recursive feasibility"
COMPARE_SECTION = "## Terminal sets: look-ahead against conservatism"
CONFIGS = ((5, 5), (10, 5), (20, 5), (10, 10))  # (H, policy frequency [Hz])
TERMINALS = ("tail", "tail:15", "tail:5", "linear")  # GapSpec.terminal_set, compared
COMPARE_RUNS = (("follow", "worst-case"), ("follow", "hard-brake"),
                ("stop-and-go", "stop-and-go"))
_PROOFS: dict = {}


def rate_settings(name: str, hz: int) -> dict:
    """The settings that run ``name`` at ``hz`` (the same time span of steady lead)."""
    return {"policy_frequency": str(hz), "simulation_frequency": str(3 * hz),
            "adversary_start": str(get_scenario(name).adversary_start * hz // 5)}


def proof_of(name: str, hz: int, terminal: str = "tail"):
    """The terminal set's invariance proof for ``name`` at ``hz`` (memoized: it depends on
    neither the horizon nor the adversary)."""
    key = (name, hz, terminal)
    if key not in _PROOFS:
        extra = {} if terminal == "tail" else {"terminal_set": terminal}
        sc = get_scenario(name).with_settings({**rate_settings(name, hz), **extra})
        _PROOFS[key] = prove_terminal_invariant(sc)
    return _PROOFS[key]


def proof_cell(r) -> str:
    return f"{r.status} ({r.seconds:.1f} s)"


def section_name(plant: str) -> str:
    return SECTION if plant == "model" else f"{SECTION} in {plant}"


def certify_times(sc, res, n: int = 8) -> tuple[float, float]:
    """Median time [ms] to re-certify the first ``n`` certified plans of a run: the exact
    LP-duality proof (``synth.linear``) and Z3 (``synth.exact.certify``)."""
    spec, sysm = sc.spec(), sc.system()
    lin, z3t = [], []
    for rec in res.records:
        c = rec.certificate
        if c is None or c.controls is None or len(lin) >= n:
            continue
        p = window_problem(sysm, spec, sc.horizon, sc.rhc_config().eps, c.x_start, c.past_u,
                           c.past_w)
        a = spec.window_assumption(sysm, len(c.past_u), sc.horizon)
        lin.append(timed(certify_linear, p, c.controls, a)[1])
        z3t.append(timed(certify, p, c.controls, a)[1])
    return _median_ms(lin), _median_ms(z3t)


def _median_ms(xs) -> float:
    return 1e3 * float(np.median(xs)) if xs else float("nan")


def bench_one(name: str, adversary: str, H: int, hz: int, steps: int, seed: int,
              plant: str, budget: float | None, terminal: str = "tail",
              certify_cost: bool = False) -> dict:
    extra = {} if budget is None else {"budget": str(budget)}
    if terminal != "tail":
        extra["terminal_set"] = terminal
    sc = get_scenario(name).with_settings({
        **extra, **rate_settings(name, hz),
        "horizon": str(H), "steps": str(steps), "plant": plant})
    t0 = time.perf_counter()
    res = run_episode(sc, seed, adversary=adversary)
    wall = time.perf_counter() - t0
    s = res.summary()
    with tempfile.TemporaryDirectory() as d:
        res.write(Path(d))
        report = audit_run(d)
    lat = np.asarray(res.latency_ms, float)
    cert = certify_times(sc, res) if certify_cost else (float("nan"),) * 2
    return {"certify_linear": cert[0], "certify_z3": cert[1],
            "scenario": name, "adversary": adversary, "H": H, "hz": hz, "steps": s["steps"],
            "terminal": terminal, "window": H + sc.spec().lookahead(sc.system()),
            "fallback_at": [i for i, v in enumerate(res.verdicts)
                            if getattr(v, "value", v) == "fallback"],
            "mean_speed": s["mean_speed"], "min_gap": s["min_gap"],
            "verdicts": s["verdicts"], "collided": s["collided"], "rho": s["robustness"],
            "median": float(np.median(lat)), "p95": float(np.percentile(lat, 95)),
            "audit": "passed" if report.ok else f"FAILED {report.failures[:1]}",
            "clock_bound": len(res.clock_bound_steps), "budget": sc.budget, "wall": wall,
            "fallback_notes": [n for n in res.notes if "fallback" in n][:2]}


HEAD = ("scenario", "adversary", "H", "rate", "steps", "dominant", "reactive", "shifted",
        "fallback", "clock-bound", "outcome", "audit", "median / p95 step")
PROOF_HEAD = ("scenario", "rate", "family", "look-ahead M", "invariance (Z3, whole set)")
COMPARE_HEAD = ("scenario", "adversary", "H", "rate", "terminal_set", "window H+M", "proof",
                "median / p95 step", "certify LP / Z3", "mean speed", "min gap",
                "fallback", "clock-bound", "outcome")


def feasibility_cells(r: dict) -> list:
    """One row of the table: a run's steps by verdict, outcome and audit."""
    v = r["verdicts"]
    ok = "collision" if r["collided"] else f"safe, rho {r['rho'] + 0.0:.3g}"
    return [r["scenario"], r["adversary"], r["H"], f"{r['hz']} Hz", r["steps"],
            v.get("dominant", 0), v.get("reactive", 0), v.get("shifted", 0),
            v.get("fallback", 0), r["clock_bound"], ok, r["audit"],
            f"{r['median']:.0f} / {r['p95']:.0f} ms"]


def proof_rows(rows) -> list[list]:
    out = []
    for name, hz in dict.fromkeys((r["scenario"], r["hz"]) for r in rows):
        p = proof_of(name, hz)
        out.append([name, f"{hz} Hz", p.family, p.lookahead, proof_cell(p)])
    return out


def compare_cells(r: dict) -> list:
    p = proof_of(r["scenario"], r["hz"], r["terminal"])
    ok = "collision" if r["collided"] else f"safe, rho {r['rho'] + 0.0:.3g}"
    return [r["scenario"], r["adversary"], r["H"], f"{r['hz']} Hz", f"`{r['terminal']}`",
            r["window"],
            proof_cell(p), f"{r['median']:.0f} / {r['p95']:.0f} ms",
            f"{r['certify_linear']:.0f} / {r['certify_z3']:.0f} ms",
            f"{r['mean_speed']:.2f} m/s", f"{r['min_gap']:.2f} m",
            _fallback_cell(r), r["clock_bound"], ok]


def _fallback_cell(r: dict) -> str:
    """The fallback steps: how many, and which (a start outside the set's feasible region
    shows as the first steps)."""
    at = r["fallback_at"]
    if not at:
        return "0"
    return f"{len(at)} (step {at[0]})" if len(at) == 1 else f"{len(at)} (steps {at[0]}-{at[-1]})"


GAP_SPEEDS = (10, 20, 30)  # [m/s] v = vl at which the smallest terminal gap is reported


def smallest_terminal_gap(terminal: str, speed: int, hz: int = 5) -> float:
    """The smallest gap [m] of a terminal state with ``v = vl = speed`` (exact membership,
    :func:`synth.exact.verify` on a window with no planned steps; bisection to 1 mm)."""
    from fractions import Fraction

    import z3

    from synth.exact import verify
    from synth.smt import holds

    extra = {} if terminal == "tail" else {"terminal_set": terminal}
    sc = get_scenario("follow").with_settings({**rate_settings("follow", hz), **extra})
    spec, sysm = sc.spec(), sc.system()
    M = spec.lookahead(sysm)

    def member(gap) -> bool:
        x = [gap, Fraction(speed), Fraction(speed)]
        if M:
            return verify(window_problem(sysm, spec, 0, None, x), [list(spec.tail)] * M)
        trace = {n: [x[i]] for i, n in enumerate(sysm.states)}  # no look-ahead: evaluate
        return z3.is_true(z3.simplify(holds(spec.window_formula(sysm, 0, 0), trace)))

    lo, hi = Fraction(0), Fraction(400)
    while hi - lo > Fraction(1, 1000):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if member(mid) else (mid, hi)
    return float(hi)


def gap_rows() -> list[list]:
    out = []
    for terminal in TERMINALS:
        out.append([f"`{terminal}`", *(f"{smallest_terminal_gap(terminal, v):.2f} m"
                                       for v in GAP_SPEEDS)])
    return out


def compare_section(rows, args, version) -> str:
    cmd = f"python -m scripts.bench.feasibility --compare-terminals --steps {args.steps}"
    if args.budget is not None:
        cmd += f" --budget {args.budget}"
    guard = f"a {args.budget} s" if args.budget is not None else "the scenario's 0.5 s"
    return "\n".join([
        COMPARE_SECTION, "",
        f"`{cmd}` -- machine: {machine()}; {version}.", "",
        "The gap family's terminal sets (`scenarios/specs.py`, setting `terminal_set`; proofs: "
        "docs/design.md, section 'The shorter terminal sets'), "
        "each proved invariant by `scenarios.terminal.prove_terminal_invariant` "
        "(Z3, the whole set), run side by side in the model-exact world (H = 10 and 5 at 5 Hz, "
        "H = 10 at 10 Hz): `tail` "
        "(today's default: M braking steps), `tail:K` (K braking steps, then the "
        "stopping-distance rows) and `linear` (no look-ahead: the stopping-distance rows at the "
        f"end of the plan). Seed {args.seed}, {args.steps} policy steps (the same time span at "
        f"10 Hz: twice the steps), {guard} wall-clock guard. Latency is the "
        "controller's own clock; 'certify LP / Z3' is the median time to re-check the run's "
        "first 8 certified plans by `synth.linear.certify_linear` and `synth.exact.certify` "
        f"(load average at the end: {load_average()}). 'fallback' names the steps: a start "
        "outside a set's feasible region (the scenario's start gap is smaller than the set asks "
        "for, table below) falls back until the ego has braked into it.", "",
        table(COMPARE_HEAD, map(compare_cells, rows)), "",
        "What each set asks for (5 Hz, follow's bounds): the smallest gap of a terminal state "
        "with the ego and the lead at the same speed (exact membership, bisection to 1 mm). "
        "The braking tail asks for `d_safe + terminal_margin` = 6 m at any speed (both brake "
        "alike); the stopping-distance rows credit the lead only one step of travel.", "",
        table(("terminal_set", *(f"v = vl = {v} m/s" for v in GAP_SPEEDS)), gap_rows()), ""])


def compare_main(args) -> None:
    version = code_version()
    rows = []
    for H, hz in ((10, 5), (5, 5), (10, 10)):
        for name, adv in COMPARE_RUNS:
            for terminal in TERMINALS:
                if hz == 10 and terminal == "tail:15":
                    terminal = "tail:30"  # the same braking time at 10 Hz
                if hz == 10 and terminal == "tail:5":
                    terminal = "tail:10"
                r = bench_one(name, adv, H, hz, args.steps * hz // 5, args.seed, "model",
                              args.budget, terminal, certify_cost=True)
                rows.append(r)
                print(f"{name:<12} {adv:<12} H={H:>2} {hz:>2} Hz {terminal:<8} "
                      f"window {r['window']:>3} "
                      f"{r['median']:.0f}/{r['p95']:.0f} ms  v {r['mean_speed']:.2f}  gap "
                      f"{r['min_gap']:.2f}  {r['verdicts']}  certify {r['certify_linear']:.0f}/"
                      f"{r['certify_z3']:.0f} ms", flush=True)
    publish(COMPARE_SECTION, compare_section(rows, args, version), args)


def section(rows, args, version) -> str:
    fallbacks = sum(r["verdicts"].get("fallback", 0) for r in rows)
    total = sum(r["steps"] for r in rows)
    cmd = "python -m scripts.bench.feasibility"
    if args.steps != 80:
        cmd += f" --steps {args.steps}"
    if args.plant != "model":
        cmd += f" --plant {args.plant}"
    if args.budget is not None:
        cmd += f" --budget {args.budget}"
    budget = rows[0]["budget"] if rows else "?"
    load = load_average()
    return "\n".join([
        section_name(args.plant), "",
        f"`{cmd}` -- machine: {machine()}; {version}.", "",
        f"Plant `{args.plant}` (`model`: the controller's own linear model, so the claim of "
        "`mpc/loop.py` applies; `highway`: highway-env), seed "
        f"{args.seed}, {args.steps} policy steps from each scenario's feasible start, per-step "
        f"budgets of 30 oracle calls (deterministic) and a {budget} s wall-clock guard "
        "('clock-bound' counts the steps where the guard changed the outcome). Each window "
        "plans H steps and looks ahead over the braking tail of the terminal condition "
        "(`scenarios/library.py`). 'audit' is `rhsim audit` on the recorded run. Latency is "
        f"the controller's own clock (load average at the end: {load}).", "",
        table(HEAD, map(feasibility_cells, rows)), "",
        f"Fallback steps in all: {fallbacks} of {total}.", "",
        "The claim's premise, the terminal set's invariance under the safe action against "
        "every admissible lead, decided by `scenarios.terminal.prove_terminal_invariant` (Z3, "
        "exact rationals, over the whole set; docs/design.md, 'Proofs: scenarios'):", "",
        table(PROOF_HEAD, proof_rows(rows)), ""])


def main(argv=None) -> None:
    ap = parser("feasibility", __doc__)
    ap.add_argument("--steps", type=int, default=80)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plant", default="model", choices=("model", "highway"))
    ap.add_argument("--scenarios", nargs="+", default=["follow", "stop-and-go"])
    ap.add_argument("--budget", type=float, default=None,
                    help="per-step wall-clock guard [s] (default: the scenario's, 0.5 s)")
    ap.add_argument("--compare-terminals", action="store_true",
                    help="compare the gap family's terminal sets instead (own section)")
    args = ap.parse_args(argv)
    if args.compare_terminals:
        compare_main(args)
        return
    version = code_version()
    rows = []
    for name in args.scenarios:
        for adv in adversary_names():
            for H, hz in CONFIGS:
                r = bench_one(name, adv, H, hz, args.steps, args.seed, args.plant, args.budget)
                rows.append(r)
                print(f"{name:<12} {adv:<12} H={H:>2} {hz:>2} Hz  {r['verdicts']}  "
                      f"audit {r['audit']}  {r['wall']:.0f} s  {r['fallback_notes']}",
                      flush=True)
    publish(section_name(args.plant), section(rows, args, version), args)


if __name__ == "__main__":
    main()
