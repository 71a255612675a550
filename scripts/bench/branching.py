"""Benchmark: branching strategies in the loop -- how often each depth of the reactive tier's
trees of affine nodes (``reactive_depth``, :class:`mpc.tiers.reactive.SearchTier`) certified
a step.

Run as ``python -m scripts.bench.branching`` (``--help`` for options). Two tables, written
to the section "## Closed loop: branching strategies (trees of affine nodes)" of
``BENCHMARKS.md`` (other sections are left alone):

1. *Where depth 0 is not enough*: the sign game (:func:`sign_game`), the continuous
   two-region analogue of the paper's reactive rock-paper-scissors (Sec. 4, Example
   "Reactive Rock, Paper, Scissors": the second move must answer the first). The state ``p``
   is the opponent's last move, ``p' = w``, ``w`` and the input ``u`` in ``[-1, 1]``; the
   guarantee ``(p >= 1/4 -> u >= 1/2) & (p <= -1/4 -> u <= -1/2)`` asks each move to answer
   the sign of the opponent's last one. In a window of ``H`` planned steps, ``u`` at the
   planned step ``t >= 1`` must answer ``w`` of step ``t - 1``: an affine law cannot
   (``u`` would need a slope ``>= 2`` on ``[-1/4, 1/4]`` and ``<= 1`` on ``[-1, 1]``), a tree
   that splits ``w`` of steps ``0 .. H-2`` at 0 can, so depth ``H - 1`` is needed. The
   opponent plays uniform random moves (seeded). The world is the model itself.
2. *The bundled driving scenarios*, ``reactive_depth`` 0 against 1 (the default is 0, see
   docs/design.md, section "Branching strategies in the loop"): ``follow`` from an
   infeasible start (gap 6 m at 30 m/s behind a lead at 25 m/s, where the open-loop tier
   fails and the search tier runs) and ``platoon``, on the model plant.

Per configuration: the steps certified by each tier and, for the reactive tier, each
depth; the fallback steps; the steps whose guarantee the executed run violates; the step
latency (median, p95).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections import Counter
from fractions import Fraction
from pathlib import Path

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from mpc.loop import RecedingHorizon, RHCConfig, Spec  # noqa: E402
from scripts.bench.harness import (  # noqa: E402
    code_version,
    load_average,
    machine,
    parser,
    publish,
    table,
)
from synth.parser import parse  # noqa: E402
from synth.systems import LinearSystem  # noqa: E402

SECTION = "## Closed loop: branching strategies (trees of affine nodes)"
GUARANTEE = "(p >= 0.25 -> u >= 0.5) & (p <= -0.25 -> u <= -0.5)"
EPS = 0.1


def sign_game(assume: str | None = None) -> tuple[LinearSystem, Spec]:
    """The sign game (module docstring): ``p' = w``, ``u, w in [-1, 1]``, the guarantee
    :data:`GUARANTEE`; ``assume`` an optional step-wise assumption (text). The safe action is
    ``u = 0`` (uncertified: it answers no sign)."""
    system = LinearSystem([[0]], [[0]], [[1]], states=["p"], inputs=["u"], disturbances=["w"])
    spec = Spec(guarantee=parse(GUARANTEE), bounds={"u": [-1, 1], "w": [-1, 1]},
                safe_action=lambda x: np.zeros(1),
                assume=None if assume is None else parse(assume))
    return system, spec


def violated(p: float, u: float) -> bool:
    """Does the executed step break the guarantee (numbers, by hand)?"""
    return (p >= 0.25 and u < 0.5) or (p <= -0.25 and u > -0.5)


def sign_run(horizon: int, depth: int, steps: int, seed: int, budget: float,
             p0: float = 0.5) -> dict:
    """One closed-loop run of the sign game against a seeded random opponent. The window
    keeps no executed step (``history = 0``): an instance of the guarantee reads ``p`` and
    ``u`` of one step, so the executed ones are decided data."""
    system, spec = sign_game()
    rhc = RecedingHorizon(system, spec, RHCConfig(horizon=horizon, eps=EPS, budget=budget,
                                                  reactive_depth=depth, history=0))
    rng = np.random.default_rng(seed)
    x = np.array([p0])
    rhc.reset(x)
    out = {"tiers": Counter(), "violations": 0, "latency": [], "rechecked": 0}
    for _ in range(steps):
        u, rec = rhc.act(x)
        out["tiers"][_key(rec)] += 1
        out["rechecked"] += rec.certificate is not None and _recheck(system, spec, horizon,
                                                                    rec, float(u[0]))
        out["violations"] += violated(float(x[0]), float(u[0]))
        out["latency"].append(rec.latency_ms)
        x_next = np.array([rng.uniform(-1.0, 1.0)])
        rhc.observe(u, x_next)
        x = x_next
    return out


def _recheck(system, spec, horizon: int, rec, u: float) -> bool:
    """``rhsim audit``'s check of a step's certificate, from its JSON alone: a tree path by
    path (:func:`scripts.audit._check_tree`), a chain by ``synth.exact.certify_affine``, a
    plan by ``synth.exact.certify``."""
    from mpc.loop import window_problem
    from scripts.audit import _check_strategy, _check_tree, _proof
    from synth.exact import certify

    cert = json.loads(json.dumps(rec.certificate.to_json()))
    past_u = np.asarray(cert["past_u"], float).reshape(-1, system.n_u)
    past_w = np.asarray(cert["past_w"], float).reshape(-1, system.n_w)
    problem = window_problem(system, spec, horizon, EPS, cert["x_start"], past_u, past_w)
    assumption = spec.window_assumption(system, len(past_u), horizon)
    sat, strategy = cert["assumption_satisfiable"], cert["strategy"]
    if strategy is None:
        controls = [[Fraction(c) for c in row] for row in cert["controls"]]
        why = _proof(lambda: certify(problem, controls, assumption), "refuted", sat)
    elif "tree" in strategy:
        why = _check_tree(strategy, cert["depth"], problem, assumption, u, past_w, "bench", sat)
    else:
        why = _check_strategy(strategy, problem, assumption, u, past_w, "bench", sat)
    return why is None


def _key(rec) -> str:
    """The step's tier, with the depth for a reactive one."""
    if rec.verdict == "reactive":
        return f"reactive d={rec.certificate.depth}"
    return str(rec.verdict)


def _searched_depth_1(rec) -> bool:
    """Did the step run a depth-1 tree search (certified or not; not skipped for time)?"""
    if rec.certificate is not None and rec.certificate.depth == 1:
        return True
    return any("depth 1)" in f and "no time left" not in f for f in rec.tiers)


def scenario_run(name: str, settings: dict, depth: int, steps: int, seed: int) -> dict:
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario
    from scripts.audit import audit_run
    from synth.robustness import robustness

    sc = get_scenario(name).with_settings({**settings, "steps": str(steps), "plant": "model",
                                           "reactive_depth": str(depth)})
    res = run_episode(sc, seed)
    phi, recs, system = sc.spec().phi, res.records, sc.system()
    trace = {n: res.states[:-1, i] for i, n in enumerate(system.states)}
    out = {"tiers": Counter(_key(r) for r in recs), "latency": [r.latency_ms for r in recs],
           "violations": sum(robustness(phi, trace, t) < 0 for t in range(len(res.u))),
           "searched": sum(_searched_depth_1(r) for r in recs)}
    with tempfile.TemporaryDirectory() as d:
        res.write(Path(d))
        out["audit"] = audit_run(d).ok
    return out


def _row(label: str, runs: list[dict], depths: range) -> list:
    tiers = sum((r["tiers"] for r in runs), Counter())
    lat = np.concatenate([r["latency"] for r in runs])
    row = [label, sum(tiers.values()), tiers.get("dominant", 0),
           *[tiers.get(f"reactive d={d}", 0) for d in depths], tiers.get("shifted", 0),
           tiers.get("fallback", 0), sum(r["violations"] for r in runs),
           f"{np.median(lat):.0f}", f"{np.percentile(lat, 95):.0f}"]
    if "audit" in runs[0]:
        row.insert(5, sum(r["searched"] for r in runs))
        row.append(f"{sum(r['audit'] for r in runs)}/{len(runs)} pass")
    else:
        certified = sum(tiers.values()) - tiers.get("fallback", 0)
        row.append(f"{sum(r['rechecked'] for r in runs)}/{certified}")
    return row


def main(argv=None) -> None:
    ap = parser("branching", __doc__)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per configuration (default 3)")
    ap.add_argument("--steps", type=int, default=30, help="steps per run (default 30)")
    ap.add_argument("--budget", type=float, default=2.0,
                    help="per-step wall-clock guard of the sign game [s] (default 2)")
    ap.add_argument("--no-scenarios", action="store_true",
                    help="skip the bundled driving scenarios (table 2)")
    args = ap.parse_args(argv)
    t0, load0 = time.perf_counter(), load_average()
    depths = range(3)
    head = ["configuration", "steps", "dominant", *[f"reactive d={d}" for d in depths],
            "shifted", "fallback", "violations", "median ms", "p95 ms", "re-checked"]
    rows = []
    for H in (2, 3):
        for D in range(H):
            runs = [sign_run(H, D, args.steps, s, args.budget) for s in range(args.seeds)]
            rows.append(_row(f"sign game, H = {H}, reactive_depth = {D}", runs, depths))
            print(rows[-1], flush=True)
    rows2 = []
    if not args.no_scenarios:
        starts = [("follow", {}, "follow"),
                  ("follow", {"gap0": "6", "ego_speed0": "30"}, "follow, gap0 6 m, v0 30 m/s"),
                  ("platoon", {"gap0": "9.5", "ego_speed0": "21"},
                   "platoon, gap0 9.5 m, v0 21 m/s")]
        for name, settings, label in starts:
            for D in (0, 1):
                runs = [scenario_run(name, settings, D, args.steps, s)
                        for s in range(args.seeds)]
                rows2.append(_row(f"{label}, reactive_depth = {D}", runs, range(2)))
                print(rows2[-1], flush=True)
    head2 = ["configuration", "steps", "dominant", "reactive d=0", "reactive d=1",
             "depth-1 searches", "shifted", "fallback", "violations", "median ms", "p95 ms",
             "rhsim audit"]
    cmd = "python -m scripts.bench.branching" + (
        f" --seeds {args.seeds}" if args.seeds != 3 else "") + (
        f" --steps {args.steps}" if args.steps != 30 else "")
    text = "\n".join([
        SECTION, "",
        f"`{cmd}` -- machine: {machine()}; {code_version()}; load average {load0} at the "
        f"start, {load_average()} at the end ({time.perf_counter() - t0:.0f} s in all; the 2 "
        "cores are shared with other jobs, so latencies vary).", "",
        "How often each depth of the reactive tier's trees of affine nodes certified a step "
        "(`reactive_depth`: the tier tries the affine chains, then trees of depth 1, 2, .. up "
        "to it while the step's clock lasts; docs/design.md, section \"Branching strategies "
        "in the loop\"). *Sign game* (`scripts/bench/branching.py: sign_game`): the state is "
        "the opponent's last move `p' = w`, `u, w in [-1, 1]`, guarantee "
        f"`{GUARANTEE}`, eps = {EPS}, from p = 0.5 against uniform random moves, "
        f"{args.seeds} seeds x {args.steps} steps, the model as the world, step budget "
        f"{args.budget:g} s. A window of H planned steps needs a tree of depth H - 1 (each "
        "planned move after the first answers the sign of a disturbance in the window, which "
        "no affine law can); 'violations' counts executed steps that break the guarantee "
        "(by hand from the numbers); 're-checked' the certified steps whose certificate "
        "passes `rhsim audit`'s check from its JSON alone (a tree path by path, "
        "`scripts.audit._check_tree`).", "",
        table(head, rows, "lrrrrrrrrrrr"), "",
    ])
    if rows2:
        text += "\n" + "\n".join([
            "The bundled driving scenarios on the model plant, the same seeds and steps, "
            "their own adversaries, default settings but for the start and `reactive_depth` "
            "(the starts are BENCHMARKS.md's: an infeasible one for `follow`, the platoon's "
            "off-centre one where the feedback law alone breaks the first windows). "
            "'depth-1 searches' counts the steps that ran a depth-1 tree search at all "
            "(not skipped for lack of time); 'violations' the steps with rho(phi, t) < 0; "
            "'rhsim audit' the recorded runs that pass it.", "",
            table(head2, rows2, "lrrrrrrrrrrl"), ""])
    publish(SECTION, text, args)


if __name__ == "__main__":
    main()
