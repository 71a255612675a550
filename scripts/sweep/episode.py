"""One episode of a sweep as one ``results.csv`` row: :func:`run_one` runs wherever the backend
puts it (in-process, a pool worker, a Ray task) and never raises for the episode's own error."""

from __future__ import annotations

import time
from pathlib import Path

from scripts.sweep.plan import Task
from scripts.sweep.schema import LANE_CHANGE, VERDICT_COLUMNS, cell, kind_of, summary_columns


def run_one(task: Task) -> dict[str, str]:
    """Run one episode and return its CSV row (strings). Never raises for an episode's own
    error: a failed episode is a row with ``status=failed`` and ``error="Type: message"`` --
    an exception, a ``sys.exit``, or user code that failed mid-episode
    (:class:`scenarios.controllers.UserCodeError`; its kept trajectory holds the steps run)."""
    from scenarios.controllers import USER_TIMEOUT_S, UserCodeError
    from scenarios.episode import run_episode

    if kind_of(task.params) == LANE_CHANGE:
        return run_lane_change_one(task)
    row = dict(task.params)
    row["trajectory"] = ""
    t0 = time.perf_counter()
    timeout = USER_TIMEOUT_S if task.user_timeout is None else task.user_timeout
    try:
        result = run_episode(task.scenario, task.seed, controller=task.controller,
                             adversary=task.scenario.adversary, user_timeout=timeout)
        s = result.summary()
        if task.keep is not None:
            result.write(Path(task.keep))  # summary.json, trajectory.csv (rhsim plot DIR)
            row["trajectory"] = task.keep
        if result.failure is not None:
            raise UserCodeError(result.failure, key=None)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 -- recorded in the row
        row = failed_row(task, exc)
        row["wall_s"] = cell(time.perf_counter() - t0)
        return row
    row.update(status="ok", error="")
    row.update({k: cell(v) for k, v in summary_cells(s, time.perf_counter() - t0,
                                                      len(result.clock_bound_steps)).items()})
    return row


def summary_cells(s: dict, wall_s: float, clock_bound_steps: int) -> dict:
    """An episode's summary flattened to the summary columns (latency and verdict counts as
    columns of their own); ``clock_bound_steps`` counts the steps the wall-clock guard
    decided (``EpisodeResult.clock_bound_steps``)."""
    lat, verdicts = s["step_latency_ms"], s["verdicts"]
    return {
        "collided": s["collided"], "min_gap": s["min_gap"], "robustness": s["robustness"],
        "satisfied": s["satisfied"], "steps_run": s["steps"], "feasible_start": s["feasible_start"],
        "latency_median_ms": lat["median"], "latency_p95_ms": lat["p95"],
        "latency_max_ms": lat["max"],
        **{f"verdict_{v}": verdicts.get(v, 0) for v in VERDICT_COLUMNS},
        "certified_steps": s["certified_steps"], "reproducible": s["reproducible"],
        "clock_bound_steps": clock_bound_steps,
        "oracle_calls": s["oracle_calls"], "final_speed": s["final_speed"],
        "mean_speed": s["mean_speed"], "wall_s": wall_s,
    }


def failed_row(task: Task, exc: BaseException) -> dict[str, str]:
    """The row of an episode that raised, or whose worker died (the pool broke) or whose
    result was lost."""
    row = dict(task.params)
    row["trajectory"] = ""
    msg = " ".join(str(exc).split())
    row.update(status="failed", error=f"{type(exc).__name__}: {msg}"[:500])
    row.update({c: "" for c in summary_columns(kind_of(task.params))})
    return row


def run_lane_change_one(task: Task) -> dict[str, str]:
    """A lane-change episode (:func:`scenarios.lanechange.run_lane_change`, the loop or the
    IDM+MOBIL baseline against car 1's adversary) as its row; never raises for the episode's
    own error (as :func:`run_one`)."""
    from scenarios.lanechange import run_lane_change

    row = dict(task.params)
    row["trajectory"] = ""
    t0 = time.perf_counter()
    try:
        result = run_lane_change(task.scenario, task.seed, controller=task.controller,
                                 adversary=task.scenario.adversary)
        if task.keep is not None:
            result.write(Path(task.keep))  # what rhsim run writes but the figure
            row["trajectory"] = task.keep
        cells = lane_change_cells(result, time.perf_counter() - t0)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 -- recorded in the row
        row = failed_row(task, exc)
        row["wall_s"] = cell(time.perf_counter() - t0)
        return row
    row.update(status="ok", error="")
    row.update({k: cell(v) for k, v in cells.items()})
    return row


def lane_change_cells(result, wall_s: float) -> dict:
    """A lane-change episode flattened to :data:`scripts.sweep.schema.
    LANE_CHANGE_SUMMARY_COLUMNS` (from its summary and its recorded states)."""
    from fractions import Fraction

    import numpy as np

    from scenarios.lanechange import robustness_per_step
    from scenarios.lateral import LANE_WIDTH

    s, sc = result.summary(), result.scenario
    lat, verdicts = s["step_latency_ms"], s["verdicts"]
    edge = Fraction(LANE_WIDTH) / 2 + sc.half_width  # the body overlaps lane 0 below it
    in_lane0 = [x[0] for x in result.states if Fraction(x[3]) < edge]
    rho = robustness_per_step(sc, result.states, result.u, result.w) if result.steps \
        else np.zeros(0)
    return {
        "collided": s["collided"],
        "min_gap": float(min(in_lane0)) if in_lane0 else float(result.states[0, 0]),
        "robustness": s["robustness"], "satisfied": s["satisfied"], "steps_run": s["steps"],
        "feasible_start": not (result.verdicts and result.verdicts[0] == "fallback"),
        "latency_median_ms": lat["median"], "latency_p95_ms": lat["p95"],
        "latency_max_ms": lat["max"],
        **{f"verdict_{v}": verdicts.get(v, 0) for v in VERDICT_COLUMNS},
        "certified_steps": s["certified_steps"],
        "reproducible": not any(r.clock_bound for r in result.records),
        "clock_bound_steps": sum(1 for r in result.records if r.clock_bound),
        "oracle_calls": s["oracle_calls"], "lane_changed": s["lane_changed"],
        "lane_change_time": s["lane_change_time"],
        "lane_changed_in_time": s["lane_changed_in_time"], "final_lane": s["final_lane"],
        "min_abs_s1": s["min_abs_s1_while_overlapping"],
        "violation_steps": int(np.sum(rho < 0)),
        "assumption_broken_steps": len(s["assumption_broken_steps"]), "wall_s": wall_s,
    }
