"""Benchmark: the platoon's reactive tier with an objective (issue 18, "The loop optimizes"),
against the tube MPC in the same run.

Run as ``python -m scripts.bench.platoon_objective`` (``--help`` for options). For the
default start and the off-centre start (``gap0 = 9.5``, ``ego_speed0 = 21``), every adversary
and seeds ``0 .. seeds-1``, it runs ``platoon`` in highway-env with ``rhc`` without an
objective (the feedback law and its continuation certify the steps), ``rhc`` with the band
objective ``abs(gap - 11) + 0.1*abs(a)`` (the reactive tier applies the first move of the
objective-best certified affine strategy, :func:`synth.linear.robust_affine`), and the
rigid-tube MPC comparator (:class:`scripts.comparators.tube_mpc.TubeMPC`, one QP per step),
interleaved in one process. Per configuration: episodes, violations (robustness < 0),
certified steps, the steps each reactive candidate certified, the band error (mean ``|gap -
d_mid|`` over all steps), the minimum gap, the mean speed and the per-step latency (median
and p95 over all steps, the controller's own clock).

A second table takes windows of the objective runs (seed 0, worst-case adversary, every
``--every``-th step) and solves each from scratch within the loop's 0.5 s step budget with
the search tier's solver, :func:`synth.solvers.affine.solve_affine` (``open_loop_stage=False``
as the loop asks): with the objective (the LP fast path, certified exactly), with it and
``lp=False`` (optimal eps-CEGIS in theta, exact), and without an objective (eps-CEGIS).

Run the same file with ``PYTHONPATH`` pointing at an older checkout (``--no-write``) to
measure "before". Writes the section "## The platoon optimizes: the objective-best affine
strategy" of BENCHMARKS.md.
"""

from __future__ import annotations

import os
import time
from collections import Counter

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from scenarios.episode import run_episode  # noqa: E402
from scenarios.library import get_scenario  # noqa: E402
from scripts.bench.harness import (  # noqa: E402
    code_version,
    load_average,
    machine,
    parser,
    publish,
    table,
)

SECTION = "## The platoon optimizes: the objective-best affine strategy"
OBJECTIVE = "abs(gap - 11) + 0.1*abs(a)"
STARTS = {"default": {}, "off-centre": {"gap0": "9.5", "ego_speed0": "21"}}
ADVERSARIES = ("worst-case", "hard-brake", "stop-and-go", "random")
LABELS = ("rhc", "rhc + objective", "tube-mpc")


def run_one(start: str, label: str, adversary: str, seed: int, steps: int) -> dict:
    settings = {"steps": str(steps), **STARTS[start]}
    if label == "rhc + objective":
        settings["objective"] = OBJECTIVE
    sc = get_scenario("platoon").with_settings(settings)
    controller = "rhc"
    if label == "tube-mpc":
        from scripts.comparators.bench_compare import _comparator, _live_ref

        controller = _live_ref(_comparator("tube-mpc", sc))
    r = run_episode(sc, seed, controller=controller, adversary=adversary)
    gaps = r.states[:, 0]
    mid = (sc.d_safe + sc.d_max) / 2
    src = Counter(str(rec.candidate) for rec in r.records
                  if rec.certificate is not None and rec.candidate is not None)
    return {"violated": bool(r.robustness < 0), "steps": r.steps, "records": r.records,
            "scenario": sc,
            "certified": sum(1 for rec in r.records if rec.certificate is not None),
            "sources": src, "band": np.abs(gaps - mid), "min_gap": float(gaps.min()),
            "speed": float(r.states[:, 1].mean()), "latency": np.asarray(r.latency_ms)}


def rows_for(outs: dict) -> list[list]:
    rows = []
    for (start, label), runs in outs.items():
        src: Counter = Counter()
        for o in runs:
            src.update(o["sources"])
        lat = np.concatenate([o["latency"] for o in runs])
        band = np.concatenate([o["band"] for o in runs])
        steps = sum(o["steps"] for o in runs)
        how = ", ".join(f"{k} {v}" for k, v in src.most_common()) if src else "n/a"
        rows.append([start, label, len(runs), sum(o["violated"] for o in runs),
                     f"{sum(o['certified'] for o in runs)}/{steps}" if label != "tube-mpc"
                     else "n/a", how, f"{band.mean():.3f}",
                     f"{min(o['min_gap'] for o in runs):.2f}",
                     f"{np.mean([o['speed'] for o in runs]):.2f}",
                     f"{np.median(lat):.1f}", f"{np.percentile(lat, 95):.1f}"])
    return rows


def windows_rows(outs: dict, every: int) -> list[list]:
    """The windows table (module docstring)."""
    from mpc.loop import window_problem
    from synth.solvers.affine import solve_affine

    rows = []
    for (start, label), runs in outs.items():
        if label != "rhc + objective":
            continue
        o = runs[0]  # the first adversary, seed 0
        sc = o["scenario"]
        for rec in o["records"][::every]:
            c = rec.certificate
            if c is None:
                continue
            problem = window_problem(sc.system(), sc.spec(), sc.horizon, sc.eps, c.x_start,
                                     c.past_u, c.past_w)
            cells = [start, rec.k]
            for prob, lp in ((problem, True), (problem, False),
                             (problem.replace(objective=None), True)):
                t0 = time.perf_counter()
                res = solve_affine(prob, sc.eps, timeout_s=0.5, open_loop_stage=False, lp=lp)
                ms = (time.perf_counter() - t0) * 1e3
                cost = "" if res.objective is None else f", J = {float(res.objective):.3f}"
                cells.append(f"{res.verdict}{cost}, {ms:.0f} ms")
            rows.append(cells)
    return rows


def main(argv=None) -> int:
    ap = parser("platoon_objective", __doc__)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--adversaries", default=",".join(ADVERSARIES))
    ap.add_argument("--labels", default=",".join(LABELS))
    ap.add_argument("--every", type=int, default=10)
    args = ap.parse_args(argv)
    advs = [a for a in args.adversaries.split(",") if a]
    labels = [x for x in args.labels.split(",") if x]
    outs: dict = {}
    for start in STARTS:
        for adv in advs:
            for seed in range(args.seeds):
                for label in labels:
                    o = run_one(start, label, adv, seed, args.steps)
                    outs.setdefault((start, label), []).append(o)
                    print(f"{start:10s} {label:16s} {adv:12s} seed {seed}: band "
                          f"{o['band'].mean():.3f} m, certified {o['certified']}/{o['steps']}, "
                          f"median {np.median(o['latency']):.1f} ms", flush=True)
    head = ["start", "controller", "episodes", "violations", "certified steps",
            "what certified them", "band error [m]", "min gap [m]", "mean speed [m/s]",
            "latency median [ms]", "latency p95 [ms]"]
    body = (f"`python -m scripts.bench.platoon_objective --seeds {args.seeds} --steps "
            f"{args.steps}` -- {machine()}; {code_version()}.\n\n"
            f"`rhsim run platoon` in highway-env, adversaries {', '.join(advs)}, seeds "
            f"0..{args.seeds - 1}, {args.steps} steps, H = 10 at 5 Hz, budget 0.5 s and 30 "
            f"oracle calls per step; 'rhc + objective' is `--set 'objective={OBJECTIVE}'`; "
            f"the off-centre start is `--set gap0=9.5 --set ego_speed0=21`. All controllers "
            f"in one process, interleaved.\n\n"
            + table(head, rows_for(outs), "llrrrlrrrrr") + "\n\n"
            f"Load average at the end of the closed-loop runs: {load_average()}.\n")
    if "rhc + objective" in labels:
        body += ("\nWindows of the objective runs (seed 0, adversary " + advs[0] + ", every "
                 f"{args.every}th step), each solved from scratch by `solve_affine` within "
                 "0.5 s (`open_loop_stage=False`, as the loop asks): verdict, exact nominal "
                 "cost J, wall clock.\n\n"
                 + table(["start", "step", "with the objective (LP fast path)",
                          "with the objective, lp=False (optimal eps-CEGIS)",
                          "without an objective (eps-CEGIS)"],
                         windows_rows(outs, args.every), "lrlll") + "\n")
    publish(SECTION, body, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
