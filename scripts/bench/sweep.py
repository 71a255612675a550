"""Sweep throughput: episodes per second in-process, on a process pool (each start method)
and on Ray, and the per-episode overhead of each backend.

``python -m scripts.bench.sweep [--no-write]`` prints a markdown table and (unless
``--no-write``) replaces the "## Sweeps" section of BENCHMARKS.md with it.

Two workloads: "small" is 16 episodes of ``follow`` with steps=20, horizon=5 (the RHC with
the worst-case adversary: Z3 every step), "trivial" is 32 one-step IDM episodes that isolate
the backend's own cost. Every backend's rows are compared with the in-process rows (timing
columns excluded). Pool times include starting the pool; Ray's include neither ``ray.init``
(timed on its own) nor its shutdown.
"""

from __future__ import annotations

import os
import sys
import time

from scripts.bench.harness import machine, parser, publish, table, timed
from scripts.sweep import backends
from scripts.sweep.plan import make_plan
from scripts.sweep.schema import TIMING_COLUMNS

SECTION = "## Sweeps"
WORKLOADS = {
    "small": dict(seeds=range(16), adversaries=None, controller="rhc",
                  settings={"steps": "20", "horizon": "5"}),
    "trivial": dict(seeds=range(32), adversaries=["random"], controller="idm",
                    settings={"steps": "1"}),
}


METHODS = ("forkserver", "spawn", "fork")


def _strip(rows):
    return sorted(tuple((k, v) for k, v in r.items() if k not in TIMING_COLUMNS)
                  for r in rows)


def _best(run, tasks, repeat: int):
    best, rows = float("inf"), None
    for _ in range(repeat):
        got = []
        _, dt = timed(run, tasks, got.append)
        if dt < best:
            best, rows = dt, got
    return best, rows


def startup(method: str) -> float:
    """In a fresh process that has imported what ``rhsim sweep`` imports: seconds from
    creating a 2-worker pool to the results of 2 one-step episodes."""
    plan = make_plan("follow", seeds=[0, 1], adversaries=["random"], controller="idm",
                     settings={"steps": "1"})
    backends.START_METHOD = method
    return timed(backends.run_process, plan.tasks, 2, lambda row: None)[1]


def measure_startup(repeat: int = 2) -> dict[str, float]:
    import subprocess

    out = {}
    for method in METHODS:
        code = f"from scripts.bench.sweep import startup; print(startup({method!r}))"
        out[method] = min(float(subprocess.run([sys.executable, "-c", code], check=True,
                                               capture_output=True, text=True).stdout)
                          for _ in range(repeat))
        print("startup", method, out[method], file=sys.stderr)
    return out


def measure(ray_ok: bool) -> tuple[list[dict], float | None]:
    import scenarios.episode  # noqa: F401 -- import cost out of the in-process timing

    results, ray_init = [], None
    backends = [("in-process", 1, "forkserver")] + [(f"pool {m}", 2, m) for m in METHODS]
    for wname, w in WORKLOADS.items():
        repeat = 2 if wname == "small" else 3
        plan = make_plan("follow", seeds=list(w["seeds"]), adversaries=w["adversaries"],
                         settings=w["settings"], controller=w["controller"])
        best: dict[str, tuple[float, list]] = {}
        for _ in range(repeat):  # interleaved rounds: the shared machine's load drifts
            for name, workers, method in backends:
                backends.START_METHOD = method
                if workers > 1:  # start the forkserver (once per process) outside the timing
                    backends.run_process(plan.tasks[:2], workers, lambda row: None)
                dt, rows = _best(lambda t, cb, n=workers: backends.run_process(t, n, cb),
                                 plan.tasks, 1)
                if name not in best or dt < best[name][0]:
                    best[name] = (dt, rows)
        ref = _strip(best["in-process"][1])
        for name, workers, _method in backends:
            dt, rows = best[name]
            results.append(dict(workload=wname, backend=name, workers=workers, seconds=dt,
                                n=len(rows), same=_strip(rows) == ref,
                                failed=sum(r["status"] != "ok" for r in rows)))
            print(results[-1], file=sys.stderr)
        backends.START_METHOD = "forkserver"
        if ray_ok:
            import ray

            if not ray.is_initialized():
                t0 = time.perf_counter()
                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
                ray_init = time.perf_counter() - t0
            # warm-up: Ray starts its workers lazily
            backends.run_ray(plan.tasks[:2], 2, lambda row: None)
            dt, rows = _best(lambda t, cb: backends.run_ray(t, 2, cb), plan.tasks, repeat)
            results.append(dict(workload=wname, backend="ray", workers=2, seconds=dt,
                                n=len(rows), same=_strip(rows) == ref,
                                failed=sum(r["status"] != "ok" for r in rows)))
            print(results[-1], file=sys.stderr)
    if ray_ok:
        import ray

        ray.shutdown()
    return results, ray_init


HEAD = ("workload", "backend", "workers", "episodes", "wall [s]", "episodes/s",
        "per episode [ms]", "vs forkserver pool [ms/episode]", "rows = in-process")


def throughput_table(results: list[dict]) -> str:
    by = {(r["workload"], r["backend"]): r for r in results}

    def cells(r: dict) -> list:
        pool = by.get((r["workload"], "pool forkserver"))
        extra = (r["seconds"] - pool["seconds"]) / r["n"] * 1000 if pool else float("nan")
        note = f" ({r['failed']} failed)" if r["failed"] else ""
        return [r["workload"], r["backend"], r["workers"], r["n"], f"{r['seconds']:.2f}",
                f"{r['n'] / r['seconds']:.2f}", f"{r['seconds'] / r['n'] * 1000:.1f}",
                "-" if r["backend"] == "pool forkserver" else f"{extra:+.1f}",
                ("yes" if r["same"] else "NO") + note]

    return table(HEAD, map(cells, results), "llrrrrrrl")


def section(results, ray_init, starts, load) -> str:
    head = (f"`python -m scripts.bench.sweep` -- machine: {machine()}; load average "
            f"{load[0]:.1f} at the start, {load[1]:.1f} at the end (the 2 cores are shared with "
            "other jobs: figures vary by up to ~2x between runs).")
    start_table = table(("start method", "pool start-up + 2 one-step episodes [s]"),
                        ([m, f"{t:.2f}"] for m, t in starts.items()), "lr")
    ray_line = ("" if ray_init is None else
                f" `ray.init(num_cpus=2)` of a local Ray took {ray_init:.1f} s (paid once per "
                "`rhsim sweep --backend ray` without `--address`, plus `ray.shutdown`).")
    return "\n".join([
        SECTION, "", head, "",
        "Throughput. Workloads: **small** = 16 episodes of `follow` with `steps=20 horizon=5` "
        "(RHC against the worst-case adversary: Z3 every step); **trivial** = 32 one-step IDM "
        "episodes (`steps=1`, random adversary), which isolate the backend's own cost per "
        "episode. Best of 2 (small) or 3 (trivial) interleaved rounds of the pool backends, "
        "then Ray's runs. Each pool run creates its pool (as a "
        "sweep does), so spawn pays its workers' imports (highway-env, Z3: ~1.7 s each) every "
        "time; the forkserver itself was started before timing, Ray was initialized and warmed "
        "up before timing. \"rows = in-process\": the backend's rows equal the in-process rows, "
        "timing columns excluded.", "",
        throughput_table(results), "",
        "Caveat on `small`: with the machine's load average at 4-8 (other jobs on the same 2 "
        "cores) the pool's 2 workers sped up the in-process run only 1.0-1.7x across runs, "
        "while Ray's 2 workers ran it in 6.5-8.8 s every time; the cause (Ray's long-lived, "
        "warmed-up workers; its per-worker thread limits such as OMP_NUM_THREADS=1; or load "
        "drift, as Ray runs after the pool rounds) is not isolated. On `trivial`, Ray's "
        "per-episode cost is within a few ms of the forkserver pool's (both ~10 ms/episode, "
        "mostly pool creation and IPC), so Ray's real overhead is `ray.init` (below).", "",
        "Start-up in a fresh process that has imported what `rhsim sweep` imports (best of 2; "
        "forkserver includes its server importing `scenarios.episode` once):" + ray_line, "",
        start_table, "",
        "`rhsim sweep` uses `forkserver` with `scenarios.episode` preloaded in the server: "
        "workers fork from a clean single-threaded process that has imported highway-env and "
        "Z3 but never created a Z3 context, so they start fast without re-importing and "
        "without inheriting the parent's threads (tqdm's monitor, the pool's own manager "
        "thread, a Ray driver) or Z3 state, which is what makes plain `fork` unsafe (it "
        "worked here, but it is the start method Python deprecates for threaded parents). "
        "`--workers 1` runs in-process, the cheapest for tiny sweeps.", ""])


def main(argv=None) -> int:
    p = parser("sweep", __doc__)
    p.add_argument("--no-ray", action="store_true")
    args = p.parse_args(argv)
    try:
        import ray  # noqa: F401

        ray_ok = not args.no_ray
    except ImportError:
        ray_ok = False
    load0 = os.getloadavg()[0]
    starts = measure_startup()
    results, ray_init = measure(ray_ok)
    publish(SECTION, section(results, ray_init, starts, (load0, os.getloadavg()[0])), args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
