"""Benchmark: the loop's choice between the open-loop plan and a reactive strategy in the
lane change (docs/design.md, section "Choosing between a plan and a strategy").

Run as ``python -m scripts.bench.plan_or_strategy`` (``--help`` for options). One table,
written to the section "## Closed loop: plan or strategy, chosen by the objective (lane change)" of
``BENCHMARKS.md`` (other sections are left alone): per configuration (car 1's start ``s1_0``,
its adversary, ``reactive_depth``, the seed) the steps each tier and depth was applied at; the
steps that compared candidates, those where a depth-1 tree was certified, and those where it
was applied because it was strictly cheaper along the nominal run; whether and when the lane
change completed; the step latency (median, p95).
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import replace

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from scenarios.lanechange import load_lane_change, run_lane_change  # noqa: E402
from scripts.bench.harness import code_version, load_average, machine, parser, publish, table  # noqa: E402,E501

SECTION = "## Closed loop: plan or strategy, chosen by the objective (lane change)"
COMMAND = "python -m scripts.bench.plan_or_strategy --steps 30 --seeds 0"
READING = """\
Reading (seed 0, at the commit above): with `reactive_depth = 1` a depth-1 tree (the branch
plans) was certified at every step of these runs, but cheaper than the plan by more than
`CHOICE_TOL`, and applied, at only 0-3 of 30 steps, and its first move differed from the
plan's at one step per run at most. Elsewhere the tree's nominal branch is the plan itself
(re-optimized, equal up to float noise) or cheaper only in its later rows, while its first
move, which must be safe whatever car 1 does at this step, is the plan's. The lane change
completed at the same time as without it in every configuration (with car 1 beside the ego,
`s1_0 = -4`, neither run completes it: both wait at lane 0's edge), and the median step
latency rose 3-4x (the branch plans' LPs on the restricted windows and the exact check of
both paths). So the bundled `lane-change.toml` keeps `reactive_depth = 0`. A tree applied at
a step gives up the next step's shifted plan (docs/design.md, "Choosing between a plan and a
strategy"); no step here fell back.
"""
CONFIGS = (  # (s1_0, adversary): the bundled start, and car 1 a little closer behind
    (-20.0, "gap-closer"),
    (-4.0, "gap-closer"),
    (-14.0, "hard-brake"),
    (-8.0, "hard-brake"),
)


def one(s1_0: float, adversary: str, depth: int, seed: int, steps: int) -> list:
    sc = replace(load_lane_change(), s1_0=s1_0, reactive_depth=depth, steps=steps)
    res = run_lane_change(sc, seed, adversary=adversary)
    applied: Counter = Counter()
    compared = tree_certified = tree_cheaper = moved = 0
    for r in res.records:
        d = None if r.certificate is None else r.certificate.depth
        applied[str(r.verdict) if d is None else f"{r.verdict} d{d}"] += 1
        if r.compared:
            compared += 1
            trees = [c for c in r.compared if c.depth]
            tree_certified += bool(trees)
            plan = r.compared[0].cost
            tree_cheaper += any(c.applied and c.cost < plan for c in trees)
            moved += any(c.applied and c.u != r.compared[0].u for c in trees)
    s = res.summary()
    lat = np.asarray(res.latency_ms, float)
    return [s1_0, adversary, depth, seed, ", ".join(f"{k} {v}" for k, v in sorted(applied.items())),
            compared, tree_certified, tree_cheaper, moved,
            "yes" if s["lane_changed"] else "no",
            "-" if s["lane_change_time"] is None else f"{s['lane_change_time']:.1f}",
            f"{np.median(lat):.0f}", f"{np.percentile(lat, 95):.0f}"]


def main(argv=None) -> None:
    ap = parser("plan_or_strategy", __doc__)
    ap.add_argument("--steps", type=int, default=30, help="policy steps per episode")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = ap.parse_args(argv)
    rows = []
    for s1_0, adv in CONFIGS:
        for depth in (0, 1):
            for seed in args.seeds:
                rows.append(one(s1_0, adv, depth, seed, args.steps))
                print(rows[-1], flush=True)
    head = ["s1_0", "adversary", "reactive_depth", "seed", "applied (steps)", "compared",
            "tree certified", "tree applied, cheaper", "another move", "lane changed", "at [s]",
            "latency median [ms]", "p95 [ms]"]
    text = "\n".join([
        SECTION, "",
        f"`{COMMAND}` ({machine()}, load {load_average()}, {code_version()}). The bundled",
        "`lane-change` scenario (its objective, budget 1 s, horizon 8) against car 1's start",
        "`s1_0` and adversary; `reactive_depth` 0 is the loop without the comparison. *compared*:",
        "steps where a certified open-loop plan was weighed against the reactive candidate;",
        "*tree certified*: of those, steps with a certified depth-1 tree; *tree applied, cheaper*:",
        "steps whose applied move is the tree's because its exact nominal cost is lower by more",
        "than `CHOICE_TOL` than the plan's; *another move*: of those, steps where the tree's",
        "first move differs from the plan's (elsewhere the tree is cheaper only in its later,",
        "nominal-branch rows, and the executed step is the same).", "",
        table(head, rows, "rrrrlrrrrlrrr"), "", READING])
    publish(SECTION, text, args)


if __name__ == "__main__":
    main()
