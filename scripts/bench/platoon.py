"""Benchmark: the platoon scenario with the reactive tier on and off, and the tier's per-step
cost against Z3's nested-quantifier query.

Run as ``python -m scripts.bench.platoon`` (``--help`` for options). For every adversary and
seeds ``0 .. seeds-1`` it runs ``platoon`` in highway-env twice, ``reactive = true`` (the
default) and ``reactive = false``, in one process, interleaved, and reports per
configuration: the steps by verdict (fallback steps are uncertified), the steps where the
run's spec is violated (``rho(phi, t) < 0``, recomputed by the reference evaluator), the run's
robustness, the mean ego speed, the controller's step latency, which reactive source
certified the steps (the continued strategy, the feedback law, solve_affine) and whether
``rhsim audit`` passes on the recorded run.

A second table starts off the band's middle (``OFF_CENTRE``), where the feedback law alone
often breaks the first windows and ``solve_affine`` has to answer within the step's budget.

The last table takes windows of the reactive runs (every ``--every``-th step of seed 0)
and times, on the same window in the same process: ``synth.solvers.affine.solve_affine`` (a strategy
the loop can play and continue), Z3's nested query ``exists u_0 forall w_0 exists u_1 ...``
(:func:`synth.solvers.nested.nested_query`: yes/no, no strategy), and what the loop's tier spent.
Both tables are written to the section "## Closed loop: platoon, reactive on vs off" of
``BENCHMARKS.md`` (other sections are left alone).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from mpc.loop import Decision, window_problem  # noqa: E402
from mpc.tiers.base import Candidate  # noqa: E402
from scenarios.episode import adversary_names, run_episode  # noqa: E402
from scenarios.library import get_scenario  # noqa: E402
from scripts.audit import audit_run  # noqa: E402
from scripts.bench.harness import code_version, machine, parser, publish, table  # noqa: E402
from synth.robustness import robustness  # noqa: E402
from synth.solvers.affine import solve_affine  # noqa: E402
from synth.solvers.nested import nested_query  # noqa: E402

SECTION = "## Closed loop: platoon, reactive on vs off"


#: A second start: 1.5 m below the band's middle, closing on the lead at 1 m/s, where the
#: feedback law alone often breaks the first windows and the synthesizer has to answer.
OFF_CENTRE = {"gap0": "9.5", "ego_speed0": "21"}


def run_one(adversary: str, seed: int, reactive: bool, steps: int, plant: str,
            start: dict | None = None) -> dict:
    sc = get_scenario("platoon").with_settings({"reactive": str(reactive), "steps": str(steps),
                                                "plant": plant, **(start or {})})
    res = run_episode(sc, seed, adversary=adversary)
    s = res.summary()
    phi = sc.spec().phi
    trace = {"gap": res.states[:-1, 0], "v": res.states[:-1, 1], "vl": res.states[:-1, 2]}
    violations = sum(1 for t in range(len(res.u)) if robustness(phi, trace, t) < 0)
    with tempfile.TemporaryDirectory() as d:
        res.write(Path(d))
        report = audit_run(d)
    lat = np.asarray(res.latency_ms, float)
    sources = Counter(r.candidate for r in res.records if r.verdict == Decision.REACTIVE)
    return {"adversary": adversary, "seed": seed, "reactive": reactive, "steps": s["steps"],
            "start": "off-centre" if start else "default",
            "verdicts": s["verdicts"], "violations": violations, "rho": s["robustness"],
            "mean_speed": s["mean_speed"], "lat": lat, "sources": sources,
            "audit": report.ok, "clock_bound": len(res.clock_bound_steps), "result": res,
            "scenario": sc}


def verdict_table(rows: list[dict]) -> str:
    lines = ["| adversary | reactive | runs | steps | dominant | reactive (continued / feedback "
             "law / solve_affine) | shifted | fallback | violations | min rho | mean speed "
             "| median / p95 / max step | audit |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    by: dict = {}
    for r in rows:
        by.setdefault((r["adversary"], r["reactive"]), []).append(r)
    for (adv, on), rs in by.items():
        v = Counter()
        for r in rs:
            v.update(r["verdicts"])
        lat = np.concatenate([r["lat"] for r in rs])
        src = Counter()
        for r in rs:
            src.update(r["sources"])
        how = (f" ({src[Candidate.CONTINUED]} / {src[Candidate.FEEDBACK]} / "
               f"{src[Candidate.AFFINE]})" if on else "")
        lines.append(
            f"| {adv} | {'on' if on else 'off'} | {len(rs)} | {sum(r['steps'] for r in rs)} "
            f"| {v.get('dominant', 0)} | {v.get('reactive', 0)}{how} | {v.get('shifted', 0)} "
            f"| {v.get('fallback', 0)} | {sum(r['violations'] for r in rs)} "
            f"| {min(r['rho'] for r in rs):.3g} "
            f"| {np.mean([r['mean_speed'] for r in rs]):.1f} m/s "
            f"| {np.median(lat):.0f} / {np.percentile(lat, 95):.0f} / {lat.max():.0f} ms "
            f"| {sum(r['audit'] for r in rs)}/{len(rs)} passed |")
    return "\n".join(lines)


def windows(rows: list[dict], every: int, timeout: float) -> list[dict]:
    """solve_affine and nested_query on windows of the reactive runs (seed 0)."""
    out = []
    for r in rows:
        if not r["reactive"] or r["seed"] != 0 or r["start"] != "default":
            continue
        res, sc = r["result"], r["scenario"]
        system, spec = sc.system(), sc.spec()
        if spec.lookback(system):  # windows with an executed past need the run's history
            continue
        for k in range(0, len(res.u), every):
            problem = window_problem(system, spec, sc.horizon, sc.eps, res.states[k])
            t0 = time.perf_counter()
            a = solve_affine(problem, sc.eps, timeout_s=timeout)
            t_aff = time.perf_counter() - t0
            t0 = time.perf_counter()
            n = nested_query(problem, sc.eps, timeout_s=timeout)
            t_nest = time.perf_counter() - t0
            out.append({"adversary": r["adversary"], "k": k, "affine": a.verdict,
                        "t_affine": t_aff, "nested": n, "t_nested": t_nest,
                        "t_loop": float(res.latency_ms[k]) / 1000,
                        "loop_source": _source(res.records[k])})
    return out


def _source(rec) -> str:
    """What certified a step: the reactive candidate, else the verdict."""
    return str(rec.candidate) if rec.verdict == Decision.REACTIVE else str(rec.verdict)


def window_table(ws: list[dict]) -> str:
    nested = {True: "sat", False: "unsat", None: "unknown"}
    return table(("adversary", "step", "solve_affine", "nested query",
                  "the loop's step (source)"),
                 ([w["adversary"], w["k"], f"{w['affine']}, {w['t_affine'] * 1000:.0f} ms",
                   f"{nested[w['nested']]}, {w['t_nested'] * 1000:.0f} ms",
                   f"{w['t_loop'] * 1000:.0f} ms ({w['loop_source']})"] for w in ws))


def section(rows, ws, args, version) -> str:
    off_centre = [r for r in rows if r["start"] != "default"]
    rows = [r for r in rows if r["start"] == "default"]
    on = [r for r in rows if r["reactive"]]
    off = [r for r in rows if not r["reactive"]]
    lat = np.concatenate([r["lat"] for r in on])
    src = Counter()
    for r in on:
        src.update(r["sources"])
    fb_on = sum(r["verdicts"].get("fallback", 0) for r in on)
    fb_off = sum(r["verdicts"].get("fallback", 0) for r in off)
    steps = sum(r["steps"] for r in on)
    t_aff = np.array([w["t_affine"] for w in ws]) * 1000
    t_nest = np.array([w["t_nested"] for w in ws]) * 1000
    cmd = "python -m scripts.bench.platoon"
    if (args.seeds, args.steps, args.every, args.timeout, args.off_steps) != (5, 100, 20, 5.0,
                                                                               40):
        cmd += (f" --seeds {args.seeds} --steps {args.steps} --every {args.every} "
                f"--timeout {args.timeout:g} --off-steps {args.off_steps}")
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = [
        SECTION, "",
        f"`{cmd}` -- machine: {machine()}; {version}.", "",
        f"`rhsim run platoon` in {args.plant}, seeds 0..{args.seeds - 1}, {args.steps} steps, "
        "H = 10 at 5 Hz, per-step budgets of 30 oracle calls and 0.5 s; the same runs with "
        "`--set reactive=false`, interleaved in one process. 'violations' counts the steps "
        "where `rho(phi, t) < 0` (the reference evaluator); 'audit' is `rhsim audit` on the "
        f"recorded run. Latency is the controller's own clock (load average at the end: {load}).",
        "", verdict_table(rows), "",
        f"Reactive on: {fb_on} fallback steps of {steps}; off: {fb_off} of "
        f"{sum(r['steps'] for r in off)}. Violations: on "
        f"{sum(r['violations'] for r in on)}, off {sum(r['violations'] for r in off)}. "
        f"Step latency with the tier on: median {np.median(lat):.0f} ms, p95 "
        f"{np.percentile(lat, 95):.0f} ms (targets 50 / 200 ms). Steps where the wall-clock "
        f"guard bound: {sum(r['clock_bound'] for r in on)}.", "",
        "What certified the reactive steps: "
        + ", ".join(f"{k or '?'} {v}" for k, v in src.most_common()) + ".", ""]
    if off_centre:
        oc = [r for r in off_centre if r["reactive"]]
        text += [
            f"From an off-centre start ({', '.join(f'{k} = {v}' for k, v in OFF_CENTRE.items())}:"
            f" 1.5 m below the band's middle, closing at 1 m/s), {args.off_steps} steps, the same "
            "seeds and adversaries:", "", table(off_centre), "",
            f"Reactive on: {sum(r['verdicts'].get('fallback', 0) for r in oc)} fallback steps of "
            f"{sum(r['steps'] for r in oc)}; off: "
            f"{sum(r['verdicts'].get('fallback', 0) for r in off_centre if not r['reactive'])}. "
            f"Steps where the 0.5 s wall-clock guard bound (marked, not reproducible): "
            f"{sum(r['clock_bound'] for r in oc)}.", ""]
    if ws:
        text += [
            f"Windows of the reactive runs (seed 0, every {args.every}th step), each solved "
            "from scratch on the same window: `solve_affine` (a strategy) against Z3's "
            f"nested-quantifier query (yes/no), {args.timeout:g} s each.", "",
            window_table(ws), "",
            f"Median: solve_affine {np.median(t_aff):.0f} ms, nested query "
            f"{np.median(t_nest):.0f} ms.", ""]
    return "\n".join(text)


def main(argv=None) -> None:
    ap = parser("platoon", __doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--every", type=int, default=20, help="window sample step (0: none)")
    ap.add_argument("--timeout", type=float, default=5.0, help="per window query [s]")
    ap.add_argument("--off-steps", type=int, default=40,
                    help="steps of the off-centre runs (0: none)")
    ap.add_argument("--plant", default="highway", choices=("model", "highway"))
    args = ap.parse_args(argv)
    version = code_version()
    rows = []
    groups = [(None, args.steps)] + ([(OFF_CENTRE, args.off_steps)] if args.off_steps else [])
    runs = [(start, steps, adv, seed, on) for start, steps in groups
            for adv in adversary_names() for seed in range(args.seeds) for on in (True, False)]
    for start, steps, adv, seed, on in runs:
        t0 = time.perf_counter()
        r = run_one(adv, seed, on, steps, args.plant, start)
        rows.append(r)
        print(f"{r['start']:<10} {adv:<12} seed {seed} reactive {'on ' if on else 'off'} "
              f"{dict(r['verdicts'])} violations {r['violations']} rho {r['rho']:.3g} "
              f"median {np.median(r['lat']):.0f} ms audit {r['audit']} "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    ws = windows(rows, args.every, args.timeout) if args.every else []
    publish(SECTION, section(rows, ws, args, version), args)


if __name__ == "__main__":
    main()
