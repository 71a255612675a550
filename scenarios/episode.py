"""One closed-loop episode: a pure function of (scenario config, seed).

``run_episode(scenario, seed)`` builds the world (:meth:`scenarios.library.Scenario.make_world`),
the controller (an :class:`scenarios.controllers.EgoController`: the receding-horizon loop of
:mod:`mpc.loop`, highway-env's IDM as the baseline, or user code) and the adversary
(:func:`episode_adversary`), runs ``scenario.steps`` policy steps and returns an
:class:`EpisodeResult` with the trajectory, the per-step verdicts and latencies, and the
outcome. :mod:`scenarios.gym_env` builds its world, adversary and robustness the same way.
No global state, no hidden randomness: the same (config, seed) gives the same result, which
is what lets a sweep farm episodes out to a process pool or Ray.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpc.loop import VERDICTS, Decision
from synth.errors import ProblemError
from synth.robustness import robustness_trace
from synth.smt import fresh_context
from synth.stl import horizon

from .adversaries import ADVERSARIES, V_MAX, make_adversary
from .controllers import (
    CONTROLLERS,
    USER_TIMEOUT_S,
    IdmController,
    UserCodeError,
    check_controller,
    make_controller,
)
from .library import Scenario

__all__ = ["CONTROLLERS", "CSV_COLUMNS", "EpisodeResult", "IdmController", "adversary_names",
           "build_adversary", "episode_adversary", "robustness_per_step", "run_episode",
           "step_json"]
CSV_COLUMNS = ("k", "time", "gap", "v", "vl", "u", "w", "verdict", "latency_ms",
               "oracle_calls", "robustness_so_far")


# ============================================================================ adversaries


class _Delayed:
    """An adversary that leaves the lead steady (acceleration 0) before step ``start``."""

    def __init__(self, inner, start: int):
        self.inner, self.start = inner, int(start)

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, k, obs, plan) -> float:
        return 0.0 if k < self.start else self.inner(k, obs, plan)


def build_adversary(scenario: Scenario, name: str, seed: int):
    """The named adversary for ``scenario``, seeded; unknown names list the known ones."""
    bounds, T, s = (scenario.al_min, scenario.al_max), scenario.period, scenario.adversary_start
    # the lead keeps the scenario's speed range (the assumption; highway-env's model limit)
    speeds = dict(v_min=scenario.vl_min, v_max=min(scenario.vl_max, V_MAX))
    if name == "worst-case":
        adv = make_adversary(name, bounds, T, system=scenario.system(),
                             spec=scenario.spec(), horizon=scenario.horizon,
                             ego_bounds=[scenario.a_min, scenario.a_max], **speeds)
        adv = _Delayed(adv, s)
    elif name == "hard-brake":
        adv = make_adversary(name, bounds, T, brake_steps=(s, s + 15), **speeds)
    elif name == "stop-and-go":
        adv = make_adversary(name, bounds, T, start_steps=(s, s + 10), **speeds)
    else:
        adv = _Delayed(make_adversary(name, bounds, T, **speeds), s)
    adv.reset(seed)
    return adv


def adversary_names() -> list[str]:
    return sorted(ADVERSARIES)


def episode_adversary(scenario: Scenario, name: str, seed: int,
                      user_timeout: float = USER_TIMEOUT_S):
    """The adversary ``name`` for ``scenario`` seeded with ``seed``: a bundled one
    (:func:`build_adversary`) or user code ``module:attr`` (each call guarded by
    ``user_timeout`` seconds); unknown names list the known ones."""
    from .controllers import is_user_ref, make_user_adversary

    check_adversary(name)
    if is_user_ref(name):
        return make_user_adversary(name, scenario, seed, user_timeout)
    return build_adversary(scenario, name, seed)


def check_adversary(name: str) -> None:
    """Raise ProblemError unless ``name`` is a bundled adversary or user code."""
    from .controllers import is_user_ref

    if name not in ADVERSARIES and not is_user_ref(name):
        raise ProblemError(f"unknown adversary {name!r}; known adversaries: "
                           f"{', '.join(adversary_names())}", key="adversary")


# ============================================================================ results


@dataclass
class EpisodeResult:
    """Everything one episode produced. Arrays have one row per policy step (``states`` one
    more: the final state)."""

    scenario: Scenario
    seed: int
    controller: str
    adversary: str
    times: np.ndarray          # (N+1,) [s]
    states: np.ndarray         # (N+1, 3) gap [m], v [m/s], vl [m/s]
    u: np.ndarray              # (N,) ego acceleration [m/s^2]
    w: np.ndarray              # (N,) lead acceleration applied [m/s^2]
    verdicts: list[str]        # (N,)
    latency_ms: np.ndarray     # (N,)
    oracle_calls: np.ndarray   # (N,)
    robustness_so_far: np.ndarray  # (N,) min of rho(phi, t) over executed t <= k
    collided: bool
    feasible_start: bool
    notes: list[str] = field(default_factory=list)
    frames: list = field(default_factory=list, repr=False)
    records: list = field(default_factory=list, repr=False)  # mpc.loop.StepRecord per step
    cut_in_step: int | None = None  # first state observed of the cut-in car as the lead
    failure: str | None = None  # why the episode stopped early (user code failed), if it did
    failure_traceback: str = field(default="", repr=False)  # the user code's traceback

    @property
    def clock_bound_steps(self) -> list[int]:
        """Steps whose outcome the wall-clock guard changed (machine-dependent)."""
        return [r.k for r in self.records if r.clock_bound]

    @property
    def assumption_broken_steps(self) -> list[int]:
        """Certified steps whose executed disturbance the assumption they were certified under
        did not admit (``StepRecord.assumption_held`` False): their certificates do not cover
        what happened."""
        return [r.k for r in self.records if r.assumption_held is False]

    @property
    def steps(self) -> int:
        return len(self.u)

    @property
    def robustness(self) -> float:
        return float(self.robustness_so_far[-1]) if len(self.robustness_so_far) else math.inf

    def summary(self) -> dict:
        """The run's outcome as ``summary.json`` holds it; a failed run (user code failed
        mid-episode) also has ``"status": "failed"`` and ``"failure"`` (why), its outcome
        being that of the steps it ran, and it is never ``satisfied``."""
        lat = self.latency_ms
        counts = {str(v): self.verdicts.count(v) for v in (*VERDICTS, "idm", "user")
                  if v in self.verdicts or v in VERDICTS}
        failed = {} if self.failure is None else {"status": "failed", "failure": self.failure}
        return {**failed,
            "scenario": self.scenario.name,
            "seed": self.seed,
            "controller": self.controller,
            "adversary": self.adversary,
            "collided": self.collided,
            "min_gap": float(np.min(self.states[:, 0])),
            "robustness": self.robustness,
            "satisfied": bool(self.robustness >= 0 and not self.collided
                              and self.failure is None),
            "steps": self.steps,
            "feasible_start": self.feasible_start,
            "step_latency_ms": {
                "median": float(np.median(lat)) if len(lat) else 0.0,
                "p95": float(np.percentile(lat, 95)) if len(lat) else 0.0,
                "max": float(np.max(lat)) if len(lat) else 0.0,
            },
            "verdicts": counts,
            "oracle_calls": int(np.sum(self.oracle_calls)),
            "final_speed": float(self.states[-1, 1]),
            "mean_speed": float(np.mean(self.states[:, 1])),
            "controller_kind": ("rhc" if self.controller == "rhc" else "idm"
                                if self.controller == "idm" else "user"),
            "adversary_kind": "user" if ":" in self.adversary else "bundled",
            "certified": self.controller == "rhc",
            "cut_in_step": self.cut_in_step,
            "cut_in_time": (None if self.cut_in_step is None
                            else float(self.times[self.cut_in_step])),
            "phi": self.scenario.phi_text,
            "config": self.scenario.to_dict(),
            "notes": self.notes[:20],
            "certified_steps": sum(1 for r in self.records if r.certificate is not None),
            "assumption_broken_steps": self.assumption_broken_steps,
            "reproducible": not self.clock_bound_steps,
            "reproducibility": (
                "deterministic: every step was decided within its oracle-call budget"
                if not self.clock_bound_steps else
                f"not reproducible: the wall-clock guard (budget "
                f"{self.scenario.budget} s) changed the outcome of step(s) "
                f"{_ranges(self.clock_bound_steps)}; raise --set budget=... or lower "
                f"max_calls"),
        }

    def rows(self):
        for k in range(self.steps):
            g, v, vl = self.states[k]
            yield (k, self.times[k], g, v, vl, self.u[k], self.w[k], self.verdicts[k],
                   self.latency_ms[k], int(self.oracle_calls[k]), self.robustness_so_far[k])

    def write(self, out: Path) -> None:
        """``summary.json``, ``trajectory.csv`` and, for receding-horizon runs,
        ``certificates.jsonl`` (one line per step: verdict, tiers, the window and the exact
        plan that was verified, what ``rhsim audit`` re-checks) into ``out`` (created).
        Floats are written with ``repr``, so the file holds exactly the numbers executed."""
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        with (out / "trajectory.csv").open("w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(CSV_COLUMNS)
            for row in self.rows():
                wr.writerow([_cell(x) for x in row])
            g, v, vl = self.states[-1]
            wr.writerow([self.steps, _cell(self.times[-1]), _cell(g), _cell(v), _cell(vl),
                         "", "", "", "", "", ""])
        if self.records:
            with (out / "certificates.jsonl").open("w") as fh:
                for r in self.records:
                    fh.write(json.dumps(step_json(r), allow_nan=False) + "\n")


# ============================================================================ the episode


@dataclass
class _Log:
    """What the loop records, step by step."""

    states: list
    u: list = field(default_factory=list)
    w: list = field(default_factory=list)
    verdicts: list = field(default_factory=list)
    latency: list = field(default_factory=list)
    calls: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    records: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    feasible: bool = True
    collided: bool = False
    cut_in_step: int | None = None
    failure: str | None = None
    failure_traceback: str = ""

    def decided(self, k: int, act) -> None:
        self.verdicts.append(act.verdict)
        self.latency.append(act.latency_ms)
        self.calls.append(act.oracle_calls)
        if act.record is not None:
            self.records.append(act.record)
        if act.verdict != Decision.FALLBACK:
            return
        if k == 0:
            self.feasible = False
            self.notes.append("no safe controller proven from the start state: "
                              + (act.note or "no dominant plan"))
        else:
            self.notes.append(f"step {k}: fallback ({act.note or 'no tier certified'})")


def run_episode(scenario: Scenario, seed: int, *, controller: str = "rhc",
                adversary: str | None = None, gif: bool = False,
                progress: Callable[[int], None] | None = None,
                user_timeout: float = USER_TIMEOUT_S) -> EpisodeResult:
    """Run one closed-loop episode (see the module docstring).

    User code (a ``module:attr`` controller or adversary) is called under
    :func:`scenarios.controllers.call_user` with the time guard ``user_timeout`` [s]. If it
    fails while being built, that :class:`~scenarios.controllers.UserCodeError` is raised;
    if it fails during the episode, the episode stops there and the result holds the steps
    that were executed and ``failure`` (the one-line reason)."""
    adv_name = adversary or scenario.adversary
    check_controller(controller, scenario)
    check_adversary(adv_name)
    fresh_context()  # reproducible: Z3 behaves as in a fresh process (see synth.smt)
    spec = scenario.spec()
    world = scenario.make_world(seed, render=gif)
    try:
        ctrl = make_controller(controller, scenario, world, spec, user_timeout)
        adv = episode_adversary(scenario, adv_name, seed, user_timeout)
        x = world.reset()
        log = _Log(states=[x])
        try:
            ctrl.reset(x, seed)
            _steps(scenario, world, ctrl, adv, x, log, gif, progress)
        except UserCodeError as exc:  # keep what was executed; say why it stopped
            log.failure = f"step {len(log.u)}: {exc}"
            log.failure_traceback = exc.traceback_text
            log.notes.append(log.failure)
        if gif:
            log.frames.append(world.frame())
    finally:
        world.close()
    return _result(scenario, seed, controller, adv_name, spec.phi, log)


def _steps(scenario, world, ctrl, adv, x, log: _Log, gif: bool, progress) -> None:
    """The policy steps of :func:`run_episode`, logged into ``log`` as each one completes (a
    step whose controller or adversary fails is not logged; an ``observe`` failing after the
    world moved leaves the step logged)."""
    for k in range(scenario.steps):
        if gif:
            log.frames.append(world.frame())
        act = ctrl.act(x)
        w = float(adv(k, x, act.plan))
        log.decided(k, act)
        x = world.step(act.u, w)
        # the command as applied (clipped to the bounds); highway-env's own action record
        # turns into its crash deceleration on a collision step
        u_applied = float(np.clip(act.u, scenario.a_min, scenario.a_max))
        log.u.append(u_applied)
        log.w.append(world.applied[1])
        log.states.append(x)
        ctrl.observe(u_applied, x)
        if log.cut_in_step is None and world.lead_switched:
            log.cut_in_step = k + 1  # the observation after step k is the new lead's
        if progress is not None:
            progress(k + 1)
        if world.collided:
            log.collided = True
            log.notes.append(f"step {k}: collision (gap {x[0]:.2f} m)")
            break


def _result(scenario, seed, controller, adv_name, phi, log: _Log) -> EpisodeResult:
    states, u, w = np.array(log.states), np.array(log.u), np.array(log.w)
    rho = _robustness_so_far(phi, states, u, w)
    return EpisodeResult(scenario=scenario, seed=seed, controller=controller,
                         adversary=adv_name, times=np.arange(len(states)) * scenario.period,
                         states=states, u=u, w=w, verdicts=log.verdicts,
                         latency_ms=np.array(log.latency), oracle_calls=np.array(log.calls),
                         robustness_so_far=rho, collided=log.collided,
                         feasible_start=log.feasible, notes=log.notes, frames=log.frames,
                         records=log.records, cut_in_step=log.cut_in_step,
                         failure=log.failure, failure_traceback=log.failure_traceback)


def step_json(r) -> dict:
    """One :class:`mpc.loop.StepRecord` as a JSON line of ``certificates.jsonl`` (with
    ``compared`` only for a step that weighed candidates by the objective)."""
    out = {"k": r.k, "verdict": r.verdict, "u": [float(v) for v in r.u],
           "tiers": r.tiers, "clock_bound": r.clock_bound,
           "assumption_held": r.assumption_held,
           "certificate": None if r.certificate is None else r.certificate.to_json()}
    if getattr(r, "compared", ()):
        out["compared"] = [c.to_json() for c in r.compared]
    if getattr(r, "model", None) is not None:  # the window's own model (mpc.models)
        out["model"] = dict(r.model)
    return out


def _cell(x):
    return repr(float(x)) if isinstance(x, (float, np.floating)) else x


def _ranges(ks: list[int]) -> str:
    shown = ", ".join(str(k) for k in ks[:10])
    return shown + (f" and {len(ks) - 10} more" if len(ks) > 10 else "")


def robustness_per_step(phi, states, u, w) -> np.ndarray:
    """``rho(phi, t)`` at every state ``t`` of an executed run whose reads fit in the run
    (``t <= N - horizon(phi)``; ``states`` has one row more than the inputs, and the last
    state reads the inputs padded by their last values)."""
    trace = {"gap": states[:, 0], "v": states[:, 1], "vl": states[:, 2],
             "a": np.append(u, u[-1]), "al": np.append(w, w[-1])}
    if len(states) <= horizon(phi):
        return np.zeros(0)  # a temporal phi: no instance's window fits in the run yet
    return robustness_trace(phi, trace)


def _robustness_so_far(phi, states, u, w) -> np.ndarray:
    """min over executed steps t <= k+1 of rho(phi, t), for k = 0..N-1: the state after the
    last step is checked too. A temporal ``phi`` (horizon h) is decided at t only when its
    window fits in the run (t <= N - h); later steps carry the minimum over the decided
    instances (the judged prefix), and +inf before any instance is decided."""
    n = len(u)
    if n == 0:
        return np.zeros(0)
    rho = np.minimum.accumulate(robustness_per_step(phi, states, u, w))
    out = np.full(n + 1, np.inf)
    out[:len(rho)] = rho
    if 0 < len(rho) <= n:
        out[len(rho):] = rho[-1]
    return out[1:]
