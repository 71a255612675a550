"""rhsim against the comparators, side by side in one process and one run (issue 18, "Figures").

``python -m scripts.comparators.bench_compare [--seeds N] [--steps N] [--scenarios a,b]
[--adversaries a,b] [--horizons 5,10,20] [--horizon-adversaries a,b] [--verify-every K]
[--quick]`` sweeps the bundled scenarios x adversaries x seeds through
:func:`scenarios.episode.run_episode` with the controllers

- ``rhc``: rhsim's certified receding-horizon loop, with the scenario's objective;
- ``rhc-shield``: the same loop with the objective off (``objective = ""``: the first
  hint that certifies is applied, the loop before it chose by an objective);
- ``idm``: highway-env's Intelligent Driver Model;
- ``robust-mpc``: :class:`scripts.comparators.robust_mpc.RobustMPC` (one QP per step);
- ``tube-mpc``: :class:`scripts.comparators.tube_mpc.TubeMPC` (band scenarios only),

and prints one markdown table per scenario: episodes, collisions, spec violations
(episodes with robustness < 0), steps certified (rhc), steps where the QP was infeasible and
steps where full braking was its only feasible plan (the MPCs), mean speed, the median and
the minimum over episodes of the minimum gap, the band error (mean ``|gap - band centre|``,
band scenarios), the per-step latency median and p95 over all steps (run_episode measures
a user controller's ``act`` the same way it records the loop's steps), the latency median and
p95 as multiples of the QP MPC's in the same run (the robust MPC's; the tube MPC's in band
scenarios, where it is the comparator that keeps the band), and the steps whose latency overran the
step's wall-clock budget (``budget``) by more than 20% (the loop's guard). A second table per
scenario gives the mean speed and minimum gap for each horizon (rhc and the robust MPC,
``horizon`` set with ``Scenario.with_settings``).

The episodes run interleaved: for each adversary and seed, every controller in turn. On a
shared machine the speed of the same code drifts by up to 1.5-2x over seconds; interleaving
gives every controller the same mix of fast and slow periods.

Every ``--verify-every``-th plan of the robust MPC on a scenario without a band is checked
afterwards against rhsim's own window problem (:func:`mpc.loop.window_problem`, the plan
followed by the scenario's braking tail) with :func:`synth.exact.certify` (exact, Z3, with
the non-vacuity check); the tables report the fraction that passes. (With a band, rhsim's
terminal set is the band law's invariant set, which no open-loop plan is asked to reach.)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import types
from dataclasses import dataclass, field

import numpy as np

from scenarios.episode import run_episode
from scenarios.library import BUNDLED, get_scenario
from synth.errors import ProblemError

ADVERSARIES = ("worst-case", "hard-brake", "stop-and-go", "random")
HORIZON_LABELS = ("rhc", "robust-mpc")
_LIVE = "rhsim_bench_compare_live"  # the module through which run_episode gets our instance


@dataclass
class Outcome:
    """One episode's figures."""

    scenario: str
    label: str
    adversary: str
    seed: int
    horizon: int
    collided: bool
    violated: bool
    steps: int
    certified: int
    infeasible: int
    braking: int
    mean_speed: float
    min_gap: float
    band_error: float
    latency_ms: np.ndarray = field(repr=False)
    checked: int = 0
    passed: int = 0
    seconds: float = 0.0


class Recorder:
    """A comparator that keeps ``(observation, plan)`` of every step (for the exact check)."""

    def __init__(self, inner):
        self.inner, self.plans = inner, []

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)
        self.plans = []

    def act(self, observation) -> float:
        a = self.inner.act(observation)
        self.plans.append((np.array(observation, float), self.inner.last_plan))
        return a


def _live_ref(obj) -> str:
    """A ``module:attr`` reference to ``obj`` itself: run_episode builds user controllers from
    references, and the bench must read the instance's counters and plans afterwards."""
    mod = sys.modules.setdefault(_LIVE, types.ModuleType(_LIVE))
    mod.controller = obj
    return f"{_LIVE}:controller"


def _comparator(label: str, scenario) -> Recorder:
    if label == "robust-mpc":
        from scripts.comparators.robust_mpc import RobustMPC

        return Recorder(RobustMPC(scenario))
    from scripts.comparators.tube_mpc import TubeMPC

    return Recorder(TubeMPC(scenario))


def check_plans(scenario, plans, every: int) -> tuple[int, int]:
    """``(checked, passed)``: every ``every``-th recorded plan (None skipped) checked by
    :func:`synth.exact.certify` on rhsim's window problem at its state (module docstring)."""
    from mpc.loop import window_problem
    from synth.exact import certify, exact_value

    system, spec, H = scenario.system(), scenario.spec(), scenario.horizon
    tail = [tuple(exact_value(a) for a in spec.tail)] * spec.lookahead(system)
    assumption = spec.window_assumption(system, 0, H)
    checked = passed = 0
    for x, plan in plans[::every]:
        if plan is None:
            continue
        problem = window_problem(system, spec, H, scenario.eps, x)
        controls = [(exact_value(float(a)),) for a in plan] + tail
        ok, sat = certify(problem, controls, assumption, timeout_s=30.0)
        checked += 1
        passed += bool(ok and sat is not False)
    return checked, passed


def run_one(scenario, label: str, adversary: str, seed: int, verify_every: int = 0) -> Outcome:
    """One episode of ``label`` (module docstring) and its figures."""
    if label == "rhc-shield":
        scenario, label_run = scenario.with_settings({"objective": ""}), "rhc"
    else:
        label_run = label
    rec = None if label_run in ("rhc", "idm") else _comparator(label, scenario)
    ref = label_run if rec is None else _live_ref(rec)
    t0 = time.perf_counter()
    r = run_episode(scenario, seed, controller=ref, adversary=adversary)
    seconds = time.perf_counter() - t0
    gaps = r.states[:, 0]
    band = (abs(gaps - (scenario.d_safe + scenario.d_max) / 2).mean() if scenario.band
            else math.nan)
    out = Outcome(scenario=scenario.name, label=label, adversary=adversary, seed=seed,
                  horizon=scenario.horizon, collided=r.collided,
                  violated=bool(r.robustness < 0), steps=r.steps,
                  certified=sum(1 for s in r.records if s.certificate is not None),
                  infeasible=rec.inner.infeasible_steps if rec else 0,
                  braking=getattr(rec.inner, "braking_steps", 0) if rec else 0,
                  mean_speed=float(r.states[:, 1].mean()), min_gap=float(gaps.min()),
                  band_error=float(band), latency_ms=np.asarray(r.latency_ms), seconds=seconds)
    if rec is not None and label == "robust-mpc" and verify_every and not scenario.band:
        out.checked, out.passed = check_plans(scenario, rec.plans, verify_every)
    return out


def labels_for(scenario) -> tuple[str, ...]:
    shield = ("rhc-shield",) if scenario.objective else ()
    return ("rhc", *shield, "idm", "robust-mpc") + (("tube-mpc",) if scenario.band else ())


def sweep(names, adversaries, seeds, steps: int, horizons, horizon_adversaries,
          verify_every: int, log=print) -> list[Outcome]:
    """Every episode of the benchmark (module docstring), in one process."""
    outcomes = []
    for name in names:
        base = get_scenario(name).with_settings({"steps": str(steps)})
        jobs = [(base, lab, adv, seed) for adv in adversaries for seed in seeds
                for lab in labels_for(base)]
        for H in horizons:
            if H != base.horizon:
                sc = base.with_settings({"horizon": str(H)})
                jobs += [(sc, lab, adv, seed) for adv in horizon_adversaries for seed in seeds
                         for lab in HORIZON_LABELS]
        for sc, lab, adv, seed in jobs:
            o = run_one(sc, lab, adv, seed, verify_every if sc is base else 0)
            log(f"{name:12s} H={sc.horizon:<3d} {lab:11s} {adv:12s} seed {seed}: "
                f"{o.seconds:6.1f} s, min gap {o.min_gap:6.2f} m, "
                f"{'VIOLATED' if o.violated else 'ok'}")
            outcomes.append(o)
    return outcomes


def _f(x: float, nd: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def table(outcomes: list[Outcome], name: str, horizon: int) -> str:
    """The main markdown table of scenario ``name`` at its base horizon."""
    rows = [o for o in outcomes if o.scenario == name and o.horizon == horizon]
    head = ("| controller | episodes | collisions | violations | certified steps | QP infeasible"
            " / braking-only steps | mean speed [m/s] | min gap median [m] | min gap min [m] "
            "| band error [m] | latency median [ms] | latency p95 [ms] | median / p95 over "
            "the QP MPC's | steps over budget +20% | QP plans passing exact check |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    ref = "tube-mpc" if any(o.label == "tube-mpc" for o in rows) else "robust-mpc"
    mpc = [o.latency_ms for o in rows if o.label == ref]
    mpc_lat = np.concatenate(mpc) if mpc else None
    mpc_median = float(np.median(mpc_lat)) if mpc else math.nan
    mpc_p95 = float(np.percentile(mpc_lat, 95)) if mpc else math.nan
    budget_ms = 1000.0 * get_scenario(name).budget
    for lab in dict.fromkeys(o.label for o in rows):
        g = [o for o in rows if o.label == lab]
        lat = np.concatenate([o.latency_ms for o in g])
        steps = sum(o.steps for o in g)
        rhc = lab.startswith("rhc")
        cert = f"{sum(o.certified for o in g)}/{steps}" if rhc else "n/a"
        over = f"{int(np.sum(lat > 1.2 * budget_ms))}/{steps}" if rhc else "n/a"
        infe = (f"{sum(o.infeasible for o in g)} / {sum(o.braking for o in g)} of {steps}"
                if lab.endswith("mpc") else "n/a")
        chk = sum(o.checked for o in g)
        ver = f"{sum(o.passed for o in g)}/{chk}" if chk else "n/a"
        band = _f(float(np.mean([o.band_error for o in g])))
        lines.append(
            f"| {lab} | {len(g)} | {sum(o.collided for o in g)} | {sum(o.violated for o in g)} "
            f"| {cert} | {infe} | {np.mean([o.mean_speed for o in g]):.2f} "
            f"| {np.median([o.min_gap for o in g]):.2f} | {min(o.min_gap for o in g):.2f} "
            f"| {band} | {np.median(lat):.1f} | {np.percentile(lat, 95):.1f} "
            f"| {_f(float(np.median(lat)) / mpc_median, 1)}x / "
            f"{_f(float(np.percentile(lat, 95)) / mpc_p95, 1)}x | {over} | {ver} |")
    return "\n".join(lines)


def horizon_table(outcomes: list[Outcome], name: str, horizons, adversaries) -> str:
    """Mean speed / median minimum gap per horizon (rhc and the robust MPC) for ``name``,
    over the episodes against ``adversaries``."""
    cols = " | ".join(f"H={H}: mean speed [m/s] / min gap median [m]" for H in horizons)
    lines = [f"| controller | {cols} |", "|---|" + "---|" * len(horizons)]
    for lab in HORIZON_LABELS:
        cells = []
        for H in horizons:
            g = [o for o in outcomes if o.scenario == name and o.label == lab
                 and o.horizon == H and o.adversary in adversaries]
            cells.append(f"{np.mean([o.mean_speed for o in g]):.2f} / "
                         f"{np.median([o.min_gap for o in g]):.2f}" if g else "n/a")
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(outcomes, names, horizons, seeds, steps, adversaries, horizon_adversaries) -> str:
    out = []
    for name in names:
        base = get_scenario(name)
        out += [f"### {name}", "",
                f"{len(seeds)} seed(s) x adversaries {', '.join(adversaries)}, {steps} steps, "
                f"H = {base.horizon}.", "", table(outcomes, name, base.horizon), ""]
        if len(horizons) > 1:
            out += [f"Horizon ({len(seeds)} seed(s) x {', '.join(horizon_adversaries)}):", "",
                    horizon_table(outcomes, name, horizons, horizon_adversaries), ""]
    return "\n".join(out)


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.comparators.bench_compare",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, help="seeds 0..N-1 (default 2)")
    p.add_argument("--steps", type=int, help="policy steps per episode (default 60)")
    p.add_argument("--scenarios", help="bundled scenarios (default: all)")
    p.add_argument("--adversaries", help=f"default: {','.join(ADVERSARIES)}")
    p.add_argument("--horizons", default="5,10,20", help="horizons of the second table")
    p.add_argument("--horizon-adversaries", default=None,
                   help="adversaries of the horizon sweep (default: --adversaries)")
    p.add_argument("--verify-every", type=int, default=5,
                   help="check every K-th robust-MPC plan exactly (0: none)")
    p.add_argument("--quick", action="store_true",
                   help="defaults of 1 seed, 20 steps, follow and platoon, hard-brake and "
                   "worst-case (options given explicitly still apply)")
    a = p.parse_args(argv)
    defaults = (dict(seeds=1, steps=20, scenarios="follow,platoon",
                     adversaries="hard-brake,worst-case") if a.quick else
                dict(seeds=2, steps=60, scenarios=",".join(BUNDLED),
                     adversaries=",".join(ADVERSARIES)))
    for key, value in defaults.items():
        if getattr(a, key) is None:
            setattr(a, key, value)
    names, advs = _csv(a.scenarios), _csv(a.adversaries)
    try:
        for n in names:
            get_scenario(n)
        unknown = [x for x in advs if x not in ADVERSARIES]
        if unknown:
            raise ProblemError(f"unknown adversary {unknown[0]!r}; known: "
                               f"{', '.join(ADVERSARIES)}", key="adversaries")
    except ProblemError as exc:
        print(f"bench_compare: error: {exc}", file=sys.stderr)
        return 2
    h_advs = _csv(a.horizon_adversaries) if a.horizon_adversaries else advs
    horizons = [int(h) for h in _csv(a.horizons)]
    seeds = list(range(a.seeds))
    t0 = time.perf_counter()
    outcomes = sweep(names, advs, seeds, a.steps, horizons, h_advs, a.verify_every,
                     log=lambda s: print(s, file=sys.stderr, flush=True))
    print(report(outcomes, names, horizons, seeds, a.steps, advs, h_advs))
    print(f"\n({len(outcomes)} episodes in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
