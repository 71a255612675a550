"""Benchmark: recursive feasibility of the lane change with the proven terminal set
(``terminal_set = "proven"``, :mod:`scenarios.lanechange_terminal`; docs/design.md, section
"The lane change's terminal set").

Run as ``python -m scripts.bench.lane_change_terminal [--seeds 0 1] [--steps 20]
[--s1 -20 -11 -4 15] [--adversaries ...]``. One row per (car 1's start ``s1_0``, adversary),
over the seeds: fallback steps; *continuation missing*: steps whose previous step was
certified but whose continuation (the last certified plan or strategy, then the mode's law)
did not certify (measured at every step by a probe that does not win and gives the step its
clock back; 0 under the proof); steps won by the continuation; lane changes completed;
collisions; latency median / p95. Nothing is written.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from scenarios.lanechange import (  # noqa: E402
    LANE_CHANGE_ADVERSARIES,
    load_lane_change,
    run_lane_change,
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--s1", type=float, nargs="+", default=[-20.0, -11.0, -4.0, 15.0])
    p.add_argument("--adversaries", nargs="+", default=list(LANE_CHANGE_ADVERSARIES))
    p.add_argument("--terminal-set", default="proven")
    args = p.parse_args(argv)
    print("| s1_0 | adversary | episodes | fallback steps | continuation missing / probed | "
          "won by the continuation | lane changed | collisions | latency median / p95 [ms] |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    cpu0 = time.process_time()
    for s1 in args.s1:
        sc = load_lane_change().with_settings({"steps": str(args.steps), "s1_0": str(s1),
                                               "terminal_set": args.terminal_set})
        for adv in args.adversaries:
            rows, probes, lat = [], [], []
            for seed in args.seeds:
                probe: list = []
                res = run_lane_change(sc, seed, adversary=adv,
                                      probe=probe if args.terminal_set == "proven" else None)
                rows.append(res)
                probes += probe
                lat.append(res.latency_ms)
            lat = np.concatenate(lat)
            fb = sum(r.verdicts.count("fallback") for r in rows)
            won = sum(1 for r in rows for rec in r.records
                      if str(rec.candidate) == "continued strategy")
            miss = sum(1 for _, ok, _ in probes if not ok)
            print(f"| {s1:g} | {adv} | {len(rows)} | {fb} | {miss} / {len(probes)} | {won} | "
                  f"{sum(r.summary()['lane_changed'] for r in rows)} | "
                  f"{sum(r.collided for r in rows)} | {np.median(lat):.0f} / "
                  f"{np.percentile(lat, 95):.0f} |", flush=True)
    print(f"\nCPU time: {time.process_time() - cpu0:.0f} s; load average "
          f"{os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
