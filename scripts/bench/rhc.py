"""Benchmark: per-step latency of the receding-horizon controller in closed loop.

Run as ``python -m scripts.bench.rhc`` (``--help`` for options). For each horizon H (default
5, 10, 20) and each per-step synthesizer (default ``eps-cegis`` and ``z3-direct``) it runs one
episode of the ``follow`` scenario against the ``worst-case`` adversary (default 100 steps,
seed 0) and reports the controller's per-step latency (median, p95, max; the controller's own
clock, :attr:`mpc.loop.StepRecord.latency_ms`), the counts of each verdict, and the rest of
each step -- the wall time between consecutive steps minus the controller's latency, which is
the worst-case adversary's own optimization plus the (~0.1 ms) simulator step.

The target is real time at 5 Hz: median <= 50 ms and p95 <= 200 ms at H = 10.

With ``--profile`` it also runs cProfile over one H = 10 step (step ``--profile-step``, default
20, of an eps-cegis episode: controller, adversary and simulator) and prints the top costs.

The table is printed and written to the section "## Closed loop: per-step latency" of
``BENCHMARKS.md`` at the repository root (other sections are left alone).
"""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import time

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
from synth.errors import SynthError  # noqa: E402

SECTION = "## Closed loop: per-step latency"
TARGET_MEDIAN_MS, TARGET_P95_MS = 50.0, 200.0


def bench_one(scenario_name: str, adversary: str, horizon: int, method: str, steps: int,
              seed: int) -> dict:
    """One episode; latency statistics [ms], verdict counts and the rest-of-step time."""
    sc = get_scenario(scenario_name).with_settings(
        {"horizon": str(horizon), "method": method, "steps": str(steps)})
    stamps: list[float] = []
    t0 = time.perf_counter()
    try:
        res = run_episode(sc, seed, controller="rhc", adversary=adversary,
                          progress=lambda k: stamps.append(time.perf_counter()))
    except SynthError as exc:  # report it in the table rather than lose the other rows
        return {"H": horizon, "method": method, "steps": len(stamps), "budget": sc.budget,
                "error": f"step {len(stamps)}: {' '.join(str(exc).split())}",
                "wall": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    lat = np.asarray(res.latency_ms, float)
    step_ms = np.diff(np.array([t0, *stamps])) * 1000.0
    rest = step_ms[1:] - lat[1:len(step_ms)]  # the first interval includes env setup
    s = res.summary()
    return {
        "H": horizon, "method": method, "steps": res.steps,
        "median": float(np.median(lat)), "p95": float(np.percentile(lat, 95)),
        "max": float(np.max(lat)), "mean": float(np.mean(lat)),
        "rest_median": float(np.median(rest)) if len(rest) else 0.0,
        "rest_p95": float(np.percentile(rest, 95)) if len(rest) else 0.0,
        "verdicts": s["verdicts"], "oracle_calls": s["oracle_calls"],
        "collided": s["collided"], "robustness": s["robustness"], "wall": wall,
        "budget": sc.budget,
    }


def profile_step(scenario_name: str, adversary: str, horizon: int, step: int, seed: int,
                 count: int = 1, top: int = 25) -> str:
    """cProfile of closed-loop steps ``step .. step+count-1`` (controller + adversary +
    simulator) as text."""
    sc = get_scenario(scenario_name).with_settings(
        {"horizon": str(horizon), "steps": str(step + count)})
    prof = cProfile.Profile()

    def progress(k: int) -> None:  # called after step k-1 completes
        if k == step:
            prof.enable()

    res = run_episode(sc, seed, controller="rhc", adversary=adversary, progress=progress)
    prof.disable()
    buf = io.StringIO()
    for k in range(step, min(step + count, res.steps)):
        buf.write(f"step {k}: verdict {res.verdicts[k]}, controller latency "
                  f"{res.latency_ms[k]:.1f} ms, oracle calls {int(res.oracle_calls[k])}\n")
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    return buf.getvalue()


HEAD = ("H", "per-step method", "median", "p95", "max", "dominant", "shifted", "reactive",
        "fallback", "oracle calls", "adversary+sim median / p95", "outcome")


def latency_cells(r: dict) -> list:
    """One row of the latency table."""
    if "error" in r:
        return [r["H"], r["method"], *["-"] * 9, f"error at {r['error']}"]
    v = r["verdicts"]
    ok = "collision" if r["collided"] else f"safe, rho {r['robustness'] + 0.0:.3g}"
    return [r["H"], r["method"], f"{r['median']:.0f} ms", f"{r['p95']:.0f} ms",
            f"{r['max']:.0f} ms", v.get("dominant", 0), v.get("shifted", 0),
            v.get("reactive", 0), v.get("fallback", 0), r["oracle_calls"],
            f"{r['rest_median']:.0f} / {r['rest_p95']:.0f} ms", ok]


H20_MEDIAN_MS, H20_P95_MS = 20.0, 100.0


def h20_target(rows: list[dict]) -> str:
    """The synthesis-core issue's closed-loop target at H = 20, with the cause of a gap."""
    r = next((r for r in rows if r["H"] == 20 and r["method"] == "eps-cegis"
              and "error" not in r), None)
    if r is None:
        return "Target at H = 20 (median <= 20 ms, p95 <= 100 ms): not measured."
    ok = r["median"] <= H20_MEDIAN_MS and r["p95"] <= H20_P95_MS
    text = (f"Target at H = 20, eps-cegis (median <= {H20_MEDIAN_MS:.0f} ms, p95 <= "
            f"{H20_P95_MS:.0f} ms): {'met' if ok else 'missed'} (median {r['median']:.0f} ms, "
            f"p95 {r['p95']:.0f} ms).")
    if not ok:
        text += (" The cause: each window is H planned steps plus the terminal condition's "
                 "braking look-ahead (30 steps at 5 Hz, the recursive-feasibility set of "
                 "`scenarios/library.py`), so an H = 20 window has 50 steps; and every executed "
                 "step is re-checked by the independent exact `synth.exact.certify` (about 40% "
                 "of a step, profiled), on top of eps-cegis (about 35%) and the exact nominal "
                 "predictions of the hints (about 15%).")
    return text


def section(rows: list[dict], args, version: str = "unknown commit") -> str:
    cmd = "python -m scripts.bench.rhc"
    extra = []
    if args.horizons != [5, 10, 20]:
        extra.append("--horizons " + " ".join(map(str, args.horizons)))
    if args.steps != 100:
        extra.append(f"--steps {args.steps}")
    if extra:
        cmd += " " + " ".join(extra)
    h10 = [r for r in rows if r["H"] == 10]
    verdict = []
    for r in h10:
        if "error" in r:
            verdict.append(f"{r['method']} not measured (error)")
            continue
        ok = r["median"] <= TARGET_MEDIAN_MS and r["p95"] <= TARGET_P95_MS
        verdict.append(f"{r['method']} {'meets' if ok else 'misses'} it "
                       f"(median {r['median']:.0f} ms, p95 {r['p95']:.0f} ms)")
    budget = rows[0]["budget"] if rows else "?"
    load = load_average()
    return "\n".join([
        SECTION, "",
        f"`{cmd}` -- machine: {machine()}; {version}.", "",
        f"Scenario `{args.scenario}`, adversary `{args.adversary}`, {args.steps} steps at 5 Hz, "
        f"seed {args.seed}, per-step budget {budget} s (the scenario's `budget`). Latency is "
        "the controller's own clock per step (window problem, hints, solve, exact "
        "verification, fallback). 'adversary+sim' is the wall time between steps minus the "
        "controller's latency: the worst-case adversary's optimization oracle plus the "
        "~0.1 ms simulator step. Verdicts count steps (see `mpc/loop.py`). One episode per "
        "row; the cores are shared with other jobs, so timings vary between runs (load "
        f"average at the end of this run: {load} over 1 / 5 / 15 min). Each Z3 call gets "
        "the budget's remaining time as its timeout, but Z3 checks it cooperatively and the "
        "Python-side encoding is not interruptible, so a step can overshoot it (see max).",
        "",
        table(HEAD, map(latency_cells, rows), "rlrrrrrrrrrl"), "",
        f"Target (real time at 5 Hz): median <= {TARGET_MEDIAN_MS:.0f} ms and p95 <= "
        f"{TARGET_P95_MS:.0f} ms at H = 10: " + ("; ".join(verdict) or "not measured") + ".",
        "", h20_target(rows), "",
    ])


def main(argv=None) -> None:
    ap = parser("rhc", __doc__)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--methods", nargs="+", default=["eps-cegis", "z3-direct"])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="follow")
    ap.add_argument("--adversary", default="worst-case")
    ap.add_argument("--profile", action="store_true", help="cProfile one H=10 step")
    ap.add_argument("--profile-step", type=int, default=20, help="first profiled step")
    ap.add_argument("--profile-count", type=int, default=1, help="steps profiled")
    args = ap.parse_args(argv)
    version = code_version()  # at the start: the code the episodes import

    rows = []
    for H in args.horizons:
        for method in args.methods:
            r = bench_one(args.scenario, args.adversary, H, method, args.steps, args.seed)
            rows.append(r)
            if "error" in r:
                print(f"H={H:>3} {method:<10} ERROR at {r['error']}", flush=True)
                continue
            print(f"H={H:>3} {method:<10} median {r['median']:7.1f} ms  p95 {r['p95']:7.1f} ms"
                  f"  max {r['max']:7.1f} ms  verdicts {r['verdicts']}  "
                  f"adversary+sim {r['rest_median']:.1f} ms  ({r['wall']:.0f} s)", flush=True)
    publish(SECTION, section(rows, args, version), args)
    if args.profile:
        print(profile_step(args.scenario, args.adversary, 10, args.profile_step, args.seed,
                           args.profile_count))


if __name__ == "__main__":
    main()
