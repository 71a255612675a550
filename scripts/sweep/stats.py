"""The figures of a sweep's report: per group (controller and adversary, grid point) the
counts, the safety rate, robustness, gap and latency of its completed episodes, and what
their steps rest on: certified and fallback steps, infeasible starts (nothing certified at
step 0) and episodes whose outcome the wall-clock guard changed (not reproducible)."""

from __future__ import annotations

import itertools
import math
import statistics

from scripts.sweep.plan import Plan
from scripts.sweep.schema import LANE_CHANGE, VERDICT_COLUMNS


def num(row: dict, col: str) -> float:
    """A numeric cell of a row (NaN when empty)."""
    v = row.get(col, "")
    return float(v) if v not in ("", None) else math.nan


def count(row: dict, col: str) -> int:
    """An integer cell of a row (0 when empty)."""
    v = row.get(col, "")
    return int(v) if v not in ("", None) else 0


def steps_of(row: dict) -> int:
    """The steps an episode ran (a lane-change row's ``steps_run``: its ``steps`` is the
    setting)."""
    return count(row, "steps_run" if "steps_run" in row else "steps")


def is_safe(row: dict) -> bool:
    """phi held at every step and nothing collided."""
    return row["satisfied"] == "True" and row["collided"] == "False"


def is_infeasible_start(row: dict) -> bool:
    """Nothing was certified at step 0: the episode started on the uncertified fallback."""
    return row["feasible_start"] == "False"


def is_reproducible(row: dict) -> bool:
    """No step's outcome depended on the wall clock (the row is the same on any machine)."""
    return row["reproducible"] == "True"


def group_stats(plan: Plan, rows: list[dict]) -> list[dict]:
    """Per (controller, adversary, grid point), in plan order: counts, safety rate,
    robustness, gap, latency, and the certified / fallback step counts, infeasible starts and
    non-reproducible episodes of the completed episodes. Each group's ``"adversary"`` is its
    label (:meth:`Plan.label`); ``"controller"`` and ``"adversary_name"`` name it."""
    groups: dict[tuple, list[dict]] = {}
    for ctrl in plan.controllers or [plan.controller]:
        for adv in plan.adversaries:
            for point in itertools.product(*(plan.grid_values[k] for k in plan.grid_keys)):
                groups[(ctrl, adv, *point)] = []
    for r in rows:
        groups.setdefault((r["controller"], r["adversary"],
                           *(r[k] for k in plan.grid_keys)), []).append(r)
    return [_stats(plan, ctrl, adv, point, rs) for (ctrl, adv, *point), rs in groups.items()]


def _stats(plan: Plan, ctrl: str, adv: str, point: list[str], rs: list[dict]) -> dict:
    ok = [r for r in rs if r["status"] == "ok"]
    rho = [num(r, "robustness") for r in ok]
    steps = sum(steps_of(r) for r in ok)
    certified = sum(count(r, "certified_steps") for r in ok)
    extra = _lane_change_stats(ok) if plan.kind == LANE_CHANGE else {}
    return {**extra,
        "adversary": plan.label(ctrl, adv), "controller": ctrl, "adversary_name": adv,
        "point": dict(zip(plan.grid_keys, point, strict=True)),
        "episodes": len(rs), "failed": len(rs) - len(ok), "completed": len(ok),
        "safe": sum(is_safe(r) for r in ok),
        "safety_rate": sum(is_safe(r) for r in ok) / len(ok) if ok else math.nan,
        "collisions": sum(r["collided"] == "True" for r in ok),
        "steps": steps,
        **{f"steps_{v}": sum(count(r, f"verdict_{v}") for r in ok) for v in VERDICT_COLUMNS},
        "certified_steps": certified,
        "certified_rate": certified / steps if steps else math.nan,
        "fallback_steps": sum(count(r, "verdict_fallback") for r in ok),
        "fallback_episodes": sum(count(r, "verdict_fallback") > 0 for r in ok),
        "infeasible_starts": sum(is_infeasible_start(r) for r in ok),
        "not_reproducible": sum(not is_reproducible(r) for r in ok),
        "clock_bound_steps": sum(count(r, "clock_bound_steps") for r in ok),
        "rho_min": min(rho) if ok else math.nan,
        "rho_median": statistics.median(rho) if ok else math.nan,
        "min_gap": min(num(r, "min_gap") for r in ok) if ok else math.nan,
        "lat_median": statistics.median(num(r, "latency_median_ms") for r in ok)
        if ok else math.nan,
        "lat_p95_max": max(num(r, "latency_p95_ms") for r in ok) if ok else math.nan,
    }


def _lane_change_stats(ok: list[dict]) -> dict:
    """A lane-change group's outcome figures: the episodes that changed lane (and by
    ``change_by``), the median time of the change [s] over those that did, the episodes whose
    ``phi`` was violated at some state and how many states, the certified steps whose
    executed disturbance broke their assumption, the least ``|s1|`` while overlapping
    lane 1."""
    times = [num(r, "lane_change_time") for r in ok if r["lane_change_time"] != ""
             and r["lane_changed"] == "True"]
    s1 = [num(r, "min_abs_s1") for r in ok if r["min_abs_s1"] != ""]
    return {
        "lane_changed": sum(r["lane_changed"] == "True" for r in ok),
        "lane_changed_in_time": sum(r["lane_changed_in_time"] == "True" for r in ok),
        "lane_change_time_median": statistics.median(times) if times else math.nan,
        "violations": sum(count(r, "violation_steps") > 0 for r in ok),
        "violation_steps": sum(count(r, "violation_steps") for r in ok),
        "assumption_broken_steps": sum(count(r, "assumption_broken_steps") for r in ok),
        "min_abs_s1": min(s1) if s1 else math.nan,
    }


def latency_by_label(plan: Plan, ok: list[dict]) -> list[list[float]]:
    """The completed episodes' median step latencies [ms], one list per label of the plan."""
    return [[num(r, "latency_median_ms") for r in ok
             if plan.label(r["controller"], r["adversary"]) == a] for a in plan.labels]
