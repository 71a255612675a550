"""Benchmark: the per-step costs of the loop besides the synthesis (issue 18, latency).

Three parts of a step of :class:`mpc.loop.RecedingHorizon`, timed around the methods that
do them, in ms per step, on short closed-loop runs (hard-brake adversary, H = 10):

* ``width`` -- ``_narrow``: the width check :func:`synth.admitted.admits_ball` (issue 19);
* ``admitted`` -- ``observe`` -> ``_admitted``: :func:`synth.admitted.admits_prefix` (not
  in the step's latency, but per-step work);
* ``window`` -- ``_step``: :func:`mpc.spec.window_problem` and the window's assumption;
* ``then_safe`` -- :meth:`mpc.plans.Plans.then_safe`: the open-loop tier's hints along the
  exact nominal prediction (inside the tiers' time).

``lane-change`` is the bundled lane change (:func:`scenarios.lanechange.run_lane_change`, its
own adversary and horizon, ``--steps`` steps).

With ``--base DIR`` (a tree of the code before, e.g. ``git archive <commit> | tar -x -C
DIR``) the same measurement runs in alternating processes, before and after, for
``--rounds`` rounds, so both see the same load; the medians over the rounds are reported.

Run: ``python -m scripts.bench.step_parts [--base DIR] [--rounds 3] [--steps 40]
[--no-write]``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

SECTION = "## The admitted checks and the window problem (issue 18, latency)"
SCENARIOS = ("follow", "stop-and-go", "platoon", "lane-change")
PARTS = (("width", "_narrow"), ("admitted", "_admitted"), ("window", "_step"),
         ("then_safe", "Plans.then_safe"))
ROOT = Path(__file__).resolve().parents[2]


def measure(tag: str, steps: int, runs: int, names) -> None:
    """Print one JSON line per scenario: ms per step of each part, in this process's code."""
    import collections
    import time

    import numpy as np

    import mpc.loop as ml
    import mpc.plans as mp
    from scenarios.library import get_scenario
    from scripts.comparators.bench_compare import run_one

    spent = collections.defaultdict(float)

    def timer(name: str, label: str) -> None:
        owner = ml.RecedingHorizon
        if "." in name:
            owner, name = getattr(mp, name.split(".")[0]), name.split(".")[1]
        f = getattr(owner, name)

        def g(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[label] += time.perf_counter() - t
        setattr(owner, name, g)

    for label, name in PARTS:
        timer(name, label)
    import synth.exact as ex

    z3_calls = [0]
    sat = ex.satisfiable

    def counted(*a, **k):  # the admitted checks' Z3 path (synth.admitted imports it lazily)
        z3_calls[0] += 1
        return sat(*a, **k)
    ex.satisfiable = counted
    for name in names:
        if name == "lane-change":  # the bundled lane change (its own adversary, H and steps)
            from scenarios.lanechange import load_lane_change, run_lane_change

            lc = load_lane_change().with_settings({"steps": str(steps)})

            def episode(lc=lc):
                return run_lane_change(lc, 0)
        else:
            sc = get_scenario(name).with_settings({"steps": steps, "horizon": 10})

            def episode(sc=sc):
                return run_one(sc, "rhc", "hard-brake", 0)
        episode()  # warm: imports, first layouts
        spent.clear()
        z3_calls[0] = 0
        lat = []
        for _ in range(runs):
            lat += list(episode().latency_ms)
        row = {"tag": tag, "scenario": name,
               **{k: 1000 * spent.get(k, 0.0) / (steps * runs) for k, _ in PARTS},
               "latency": float(np.median(lat)), "p95": float(np.percentile(lat, 95)),
               "z3": z3_calls[0]}
        print(json.dumps(row), flush=True)


def _run(tree: Path, tag: str, args) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    # -P: not this file's folder first on sys.path (scripts/bench/synth.py is not synth)
    out = subprocess.run([sys.executable, "-P", str(Path(__file__).resolve()), "--measure", tag,
                          "--steps", str(args.steps), "--runs", str(args.runs)],
                         cwd=tree, env=env, text=True, capture_output=True, check=True)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def main(argv=None) -> None:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "--measure":
        tag = argv[1]
        steps = int(argv[argv.index("--steps") + 1])
        runs = int(argv[argv.index("--runs") + 1])
        measure(tag, steps, runs, SCENARIOS)
        return
    from scripts.bench.harness import code_version, load_average, machine, parser, publish, table

    ap = parser("step_parts", __doc__)
    ap.add_argument("--base", type=Path, help="a tree of the code before (alternated)")
    ap.add_argument("--base-label", default="the tree given by --base",
                    help="what the base tree is, for the section's text")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--runs", type=int, default=2, help="runs per scenario and round")
    args = ap.parse_args(argv)
    rows: list[dict] = []
    loads = []
    for _ in range(args.rounds):
        if args.base is not None:
            rows += _run(args.base, "before", args)
        rows += _run(ROOT, "after", args)
        loads.append(load_average())
    tags = ["before", "after"] if args.base is not None else ["after"]

    def med(sc, tag, key):
        return statistics.median(r[key] for r in rows if r["scenario"] == sc and r["tag"] == tag)

    body = []
    for sc in SCENARIOS:
        for key, _ in (*PARTS, ("latency", ""), ("p95", ""), ("z3", "")):
            cells = [sc, {"latency": "step latency (median)", "p95": "step latency (p95)",
                          "z3": "Z3 calls of the admitted checks (per round)"}.get(key, key)]
            vals = [med(sc, t, key) for t in tags]
            cells += [f"{v:.0f}" if key == "z3" else f"{v:.2f}" for v in vals]
            if len(vals) == 2:
                cells.append(f"{vals[0] / vals[1]:.1f}x" if key != "z3" and vals[1] else "")
            body.append(cells)
    head = ["scenario", "part", *(f"{t} [ms/step]" for t in tags)]
    if len(tags) == 2:
        head.append("speed-up")
    cmd = "python -m scripts.bench.step_parts" + (f" --base {args.base}" if args.base else "")
    text = "\n".join([
        SECTION, "",
        f"Command: `{cmd} --rounds {args.rounds} --steps {args.steps} --runs {args.runs}` "
        f"(before: {args.base_label}; after: this tree; "
        f"{args.rounds} rounds of alternating processes; medians over the rounds of the ms "
        f"per step over {args.runs} runs of {args.steps} steps, hard-brake, H = 10; the lane "
        f"change: the bundled one, its adversary and H). "
        f"Machine: {machine()}; code: {code_version()}; load average per round: "
        f"{'; '.join(loads)}.", "",
        "`width`: `RecedingHorizon._narrow` (`synth.admitted.admits_ball`); `admitted`: "
        "`RecedingHorizon._admitted` (`admits_prefix`, after the step); `window`: "
        "`RecedingHorizon._step` (`mpc.spec.window_problem` and the window's assumption); "
        "`then_safe`: `mpc.plans.Plans.then_safe` (the hints' exact nominal prediction, "
        "part of the dominant tier's time). "
        "Both admitted checks stay exact (docs/design.md, section \"The admitted checks, fast "
        "and exact\"): a witness or a refutation checked in integers, else Z3 (counted).", "",
        table(head, body, "ll" + "r" * (len(head) - 2)), "",
        "On a shared machine the step latencies vary by +-30% between rounds; the parts timed "
        "here are what this change touches. The first steps of a run pay for the new layouts "
        "once (the rows of each window length, ~5-10 ms, where `env_lipschitz` paid ~20 ms "
        "before).", ""])
    publish(SECTION, text, args)


if __name__ == "__main__":
    main()
