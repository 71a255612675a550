"""Benchmark: the ``lane-change`` scenario, seeds x adversaries, the receding-horizon loop
against highway-env's own IDM+MOBIL lane changing (:class:`scenarios.lanechange._Idm`).

Run as ``python -m scripts.bench.lane_change [--seeds 0 1] [--steps 40] [--adversaries ...]``.
For every (controller, adversary, seed) it runs one episode and prints one markdown row per
(controller, adversary) aggregated over the seeds: episodes, collisions, episodes violating
the spec (``robustness < 0``), fallback steps, lane changes completed (``lane_changed``) and
in time (``change_by``), steps certified per tier (dominant / reactive / shifted), the
controller's per-step latency (median and p95 over all steps, its own wall clock) and its
per-step CPU time (``time.process_time``: what the step costs on a machine shared with other
work, where the wall clock measures the load), and the CPU time of the whole sweep. Nothing
is written; paste the table into BENCHMARKS.md.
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
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--adversaries", nargs="+", default=list(LANE_CHANGE_ADVERSARIES))
    p.add_argument("--controllers", nargs="+", default=["rhc", "idm"])
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    sc = load_lane_change().with_settings(
        {"steps": str(args.steps), **dict(s.split("=", 1) for s in args.settings)})
    print("| controller | adversary | episodes | collisions | violated | fallback steps | "
          "lane changed (in time) | dominant / reactive / shifted | latency median / p95 "
          "[ms] | CPU median / p95 [ms] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    cpu0 = time.process_time()
    for ctrl in args.controllers:
        for adv in args.adversaries:
            results = [run_lane_change(sc, seed, controller=ctrl, adversary=adv)
                       for seed in args.seeds]
            rows = [r.summary() for r in results]
            lat = np.concatenate([r.latency_ms for r in results])
            v = {k: sum(r["verdicts"].get(k, 0) for r in rows)
                 for k in ("dominant", "reactive", "shifted", "fallback")}
            med, p95 = float(np.median(lat)), float(np.percentile(lat, 95))
            cpu = np.concatenate([r.cpu_ms for r in results])
            cmed, c95 = float(np.median(cpu)), float(np.percentile(cpu, 95))
            lc = sum(r["lane_changed"] for r in rows)
            lct = sum(r["lane_changed_in_time"] for r in rows)
            cert = "-" if ctrl != "rhc" else f"{v['dominant']} / {v['reactive']} / {v['shifted']}"
            lat_txt = f"{med:.0f} / {p95:.0f}" if ctrl == "rhc" else f"{med:.2f} / {p95:.2f}"
            print(f"| {ctrl} | {adv} | {len(rows)} | {sum(r['collided'] for r in rows)} | "
                  f"{sum(r['robustness'] < 0 for r in rows)} | "
                  f"{v['fallback'] if ctrl == 'rhc' else '-'} | {lc} ({lct}) | {cert} | "
                  f"{lat_txt} | {cmed:.0f} / {c95:.0f} |", flush=True)
    print(f"\nCPU time of the sweep: {time.process_time() - cpu0:.0f} s; load average "
          f"{os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
