"""Benchmark: what the loop's certificate costs, and what choosing by an objective buys.

1. **Certification.** Every certified step of short closed-loop runs (follow and stop-and-go:
   plans; platoon: affine strategies) is re-checked in the same process by
   :func:`synth.linear.certify_linear` / ``certify_linear_affine`` (exact LP-duality proofs in
   integers) and by :func:`synth.exact.certify` / ``certify_affine`` (Z3); median and p95 per
   window, and how many windows each decides.
2. **Choosing.** The same scenarios run with and without ``objective`` (the dominant tier
   minimizing it with :func:`synth.linear.robust_plan`, or applying the first certified hint):
   mean speed, minimum gap, certified steps, latency.

Run: ``python -m scripts.bench.choose [--steps 40] [--seeds 2] [--no-write]``.
"""

from __future__ import annotations

import statistics
from fractions import Fraction

import numpy as np

from mpc.loop import window_problem
from scenarios.episode import run_episode
from scenarios.library import get_scenario
from scripts.bench.harness import code_version, load_average, machine, parser, publish, table, timed
from synth.exact import certify, certify_affine
from synth.linear import certify_linear, certify_linear_affine

SECTION = "## The loop chooses: exact certificates and objectives"
OBJECTIVE = "abs(v - 30) + 0.1*abs(a)"
RUNS = (("follow", "hard-brake"), ("stop-and-go", "stop-and-go"), ("platoon", "worst-case"))


def _windows(name: str, adversary: str, steps: int):
    """(problem, assumption, certificate) of every certified step of one run."""
    sc = get_scenario(name).with_settings({"steps": str(steps), "budget": "60"})
    run = run_episode(sc, 0, adversary=adversary)
    spec, sysm = sc.spec(), sc.system()
    for rec in run.records:
        c = rec.certificate
        if c is None:
            continue
        p = window_problem(sysm, spec, sc.horizon, sc.rhc_config().eps, c.x_start, c.past_u,
                           c.past_w)
        yield p, spec.window_assumption(sysm, len(c.past_u), sc.horizon), c


def certification_rows(steps: int) -> list[list]:
    rows = []
    for name, adversary in RUNS:
        lin_t, z3_t, decided, n = [], [], 0, 0
        for p, a, c in _windows(name, adversary, steps):
            if c.controls is not None:
                got, tl = timed(certify_linear, p, c.controls, a)
                want, tz = timed(certify, p, c.controls, a)
            else:
                v = [[Fraction(x) for x in r] for r in c.strategy["v"]]
                K = [[[Fraction(g) for g in r] for r in Kk] for Kk in c.strategy["K"]]
                got, tl = timed(certify_linear_affine, p, v, K, a)
                want, tz = timed(certify_affine, p, v, K, a)
            assert got is None or got == want, (name, got, want)
            decided += got is not None
            n += 1
            lin_t.append(tl * 1000)
            z3_t.append(tz * 1000)
        kind = "plans" if name != "platoon" else "affine strategies"
        rows.append([name, kind, f"{decided}/{n}", _ms(lin_t), _ms(z3_t),
                     f"{statistics.median(z3_t) / statistics.median(lin_t):.1f}x"])
    return rows


def choosing_rows(steps: int, seeds: int) -> list[list]:
    rows = []
    for name, adversary in RUNS[:2]:
        for objective in ("", OBJECTIVE):
            sc = get_scenario(name).with_settings({"steps": str(steps), "objective": objective})
            outs = [run_episode(sc, seed, adversary=adversary) for seed in range(seeds)]
            lat = np.concatenate([r.latency_ms for r in outs])
            certified = sum(1 for r in outs for rec in r.records if rec.certificate is not None)
            rows.append([name, objective or "(none: first certified hint)",
                         f"{np.mean([r.states[:, 1].mean() for r in outs]):.2f}",
                         f"{min(r.states[:, 0].min() for r in outs):.2f}",
                         f"{min(r.robustness for r in outs):.3f}",
                         f"{certified}/{sum(r.steps for r in outs)}",
                         f"{np.median(lat):.1f}", f"{np.percentile(lat, 95):.1f}"])
    return rows


def horizon_rows(steps: int, seeds: int, horizons=(5, 10, 20)) -> list[list]:
    """Mean speed / minimum gap of the loop with the objective for each horizon (the
    hard-brake and stop-and-go leads, which do not change with H)."""
    rows = []
    for name, adversary in (("follow", "hard-brake"), ("stop-and-go", "stop-and-go")):
        cells = [name, adversary]
        for H in horizons:
            sc = get_scenario(name).with_settings({"steps": str(steps), "horizon": str(H),
                                                   "objective": OBJECTIVE})
            outs = [run_episode(sc, seed, adversary=adversary) for seed in range(seeds)]
            certified = sum(1 for r in outs for rec in r.records if rec.certificate is not None)
            cells.append(f"{np.mean([r.states[:, 1].mean() for r in outs]):.2f} / "
                         f"{min(r.states[:, 0].min() for r in outs):.2f} "
                         f"({certified}/{sum(r.steps for r in outs)})")
        rows.append(cells)
    return rows


def _ms(xs) -> str:
    return f"{statistics.median(xs):.1f} / {np.percentile(xs, 95):.1f}"


def main(argv=None) -> None:
    ap = parser("choose", __doc__)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    cert = table(["run", "certificates", "decided by synth.linear",
                  "synth.linear median / p95 [ms]", "Z3 (synth.exact) median / p95 [ms]",
                  "median speed-up"], certification_rows(args.steps), "llrrrr")
    choose = table(["scenario", "objective", "mean speed [m/s]", "min gap [m]",
                    "robustness", "certified steps", "latency median [ms]", "p95 [ms]"],
                   choosing_rows(args.steps, args.seeds), "llrrrrrr")
    hz = table(["scenario", "lead", "H = 5", "H = 10", "H = 20"],
               horizon_rows(args.steps, args.seeds), "llrrr")
    text = "\n".join([
        SECTION, "",
        f"`python -m scripts.bench.choose --steps {args.steps} --seeds {args.seeds}` "
        f"({machine()}, load {load_average()}, {code_version()}).", "",
        "Certification of every certified step of one run each (60 s step budget, so the "
        "wall clock decides nothing), both checkers on the same windows in the same process; "
        "every proof of synth.linear agreed with Z3:", "", cert, "",
        "The loop with and without an objective (the default 0.5 s step budget), the same "
        f"seeds 0..{args.seeds - 1} and adversaries:", "", choose, "",
        f"What the horizon buys with the objective `{OBJECTIVE}`: mean speed [m/s] / minimum "
        "gap [m] (certified steps):", "", hz, ""])
    publish(SECTION, text, args)


if __name__ == "__main__":
    main()
