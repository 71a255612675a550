"""The columns of ``results.csv`` and the text of their cells: the key columns, one column per
scenario setting, the status columns and the episode's flattened summary.

What an episode's steps rest on is in its row, not only whether it was safe: ``verdict_*``
(the steps each tier decided; ``verdict_fallback`` the uncertified safe-action steps),
``certified_steps`` (steps with an exact certificate, what ``rhsim audit`` re-checks),
``feasible_start`` (False: nothing was certified at step 0, the run started on the fallback),
``reproducible`` and ``clock_bound_steps`` (False / the steps whose outcome the wall-clock
guard changed: the row may differ on another machine)."""

from __future__ import annotations

from collections.abc import Sequence

VERDICT_COLUMNS = ("dominant", "reactive", "shifted", "fallback", "idm", "user")
"""The step verdicts counted per episode (``verdict_NAME``): the loop's tiers
(:class:`mpc.records.Decision`), then the uncertified steps of the IDM baseline and of user
controllers."""
KEY_COLUMNS = ("scenario", "seed", "adversary", "controller")
SUMMARY_COLUMNS = (
    "collided", "min_gap", "robustness", "satisfied", "steps_run", "feasible_start",
    "latency_median_ms", "latency_p95_ms", "latency_max_ms",
    *(f"verdict_{v}" for v in VERDICT_COLUMNS),
    "certified_steps", "reproducible", "clock_bound_steps",
    "oracle_calls", "final_speed", "mean_speed", "wall_s",
)
BOOL_COLUMNS = ("collided", "satisfied", "feasible_start", "reproducible")
INT_COLUMNS = ("steps_run", "oracle_calls", "certified_steps", "clock_bound_steps",
               *(f"verdict_{v}" for v in VERDICT_COLUMNS))
TIMING_COLUMNS = ("latency_median_ms", "latency_p95_ms", "latency_max_ms", "wall_s")
"""Columns that depend on the machine and its load, not on (config, seed)."""

LANE_CHANGE = "lane-change"
"""The kind of a lane-change sweep (:mod:`scenarios.lanechange`): its own settings and
summary columns; a car-following sweep's columns are unchanged by it."""
LANE_CHANGE_SUMMARY_COLUMNS = (
    "collided", "min_gap", "robustness", "satisfied", "steps_run", "feasible_start",
    "latency_median_ms", "latency_p95_ms", "latency_max_ms",
    *(f"verdict_{v}" for v in VERDICT_COLUMNS),
    "certified_steps", "reproducible", "clock_bound_steps", "oracle_calls",
    "lane_changed", "lane_change_time", "lane_changed_in_time", "final_lane",
    "min_abs_s1", "violation_steps", "assumption_broken_steps", "wall_s",
)
"""A lane-change episode's flattened summary (:meth:`scenarios.lanechange.LaneChangeResult.
summary`): ``steps_run`` the steps it ran (``steps`` is the setting), ``min_gap`` the least gap
to the lead while the ego's body overlaps lane 0, ``min_abs_s1`` the least ``|s1|`` while it
overlaps lane 1 (empty: never), ``lane_change_time`` [s] (empty: no lane change),
``violation_steps`` the states at which ``phi``'s robustness is negative,
``assumption_broken_steps`` the certified steps whose executed disturbance broke their
assumption (``assumption_held`` false)."""
NULLABLE_COLUMNS = ("lane_change_time", "min_abs_s1")
"""Summary cells that are empty in an ``ok`` row when there is nothing to measure."""
LANE_CHANGE_BOOL_COLUMNS = (*BOOL_COLUMNS, "lane_changed", "lane_changed_in_time")
LANE_CHANGE_INT_COLUMNS = (*INT_COLUMNS,
                           "final_lane", "violation_steps", "assumption_broken_steps")


def kind_of(row: dict) -> str:
    """``"lane-change"`` for a lane-change row or task (its setting ``s1_0``), else
    ``"gap"``."""
    return LANE_CHANGE if "s1_0" in row else "gap"


def summary_columns(kind: str = "gap") -> tuple[str, ...]:
    """The summary columns of a sweep of ``kind``."""
    return LANE_CHANGE_SUMMARY_COLUMNS if kind == LANE_CHANGE else SUMMARY_COLUMNS


def typed_columns(kind: str = "gap") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The boolean and the integer summary columns of a sweep of ``kind``."""
    if kind == LANE_CHANGE:
        return LANE_CHANGE_BOOL_COLUMNS, LANE_CHANGE_INT_COLUMNS
    return BOOL_COLUMNS, INT_COLUMNS


def setting_columns(kind: str = "gap") -> list[str]:
    """One column per flat scenario setting (:data:`scenarios.settings.FLAT`, in its order;
    a lane change's: the fields of :class:`scenarios.lanechange.LaneChange` but ``name``)
    but ``adversary``, a key column."""
    if kind == LANE_CHANGE:
        from dataclasses import fields

        from scenarios.lanechange import LaneChange

        return [f.name for f in fields(LaneChange) if f.name not in ("name", "adversary")]
    from scenarios.settings import FLAT

    return [key for key in FLAT if key != "adversary"]


def columns(grid_keys: Sequence[str] = (), kind: str = "gap") -> list[str]:
    """The ``results.csv`` header (the same for every sweep of a kind: the grid keys are
    settings)."""
    return [*KEY_COLUMNS, *setting_columns(kind), "status", "error", "trajectory",
            *summary_columns(kind)]


def episode_key(row: dict) -> tuple[str, ...]:
    """The resume key of a row or task: the parameters and every setting."""
    skip = {"status", "error", "trajectory", *summary_columns(kind_of(row))}
    return tuple(f"{k}={row[k]}" for k in row if k not in skip)


def cell(x) -> str:
    """A value as its results.csv cell (floats by ``repr``: they read back exactly)."""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return repr(x)
    return "" if x is None else str(x)


def scenario_kind(scenario) -> str:
    """``"lane-change"`` for a :class:`scenarios.lanechange.LaneChange`, else ``"gap"``."""
    from scenarios.lanechange import LaneChange

    return LANE_CHANGE if isinstance(scenario, LaneChange) else "gap"


def setting_params(scenario) -> dict[str, str]:
    """Every setting of ``scenario`` as its results.csv cell."""
    return {k: cell(getattr(scenario, k)) for k in setting_columns(scenario_kind(scenario))}
