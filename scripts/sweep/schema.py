"""The columns of ``results.csv`` and the text of their cells: the key columns, one column per
scenario setting, the status columns and the episode's flattened summary."""

from __future__ import annotations

from collections.abc import Sequence

VERDICT_COLUMNS = ("dominant", "reactive", "shifted", "fallback", "idm")
KEY_COLUMNS = ("scenario", "seed", "adversary", "controller")
SUMMARY_COLUMNS = (
    "collided", "min_gap", "robustness", "satisfied", "steps", "feasible_start",
    "latency_median_ms", "latency_p95_ms", "latency_max_ms",
    *(f"verdict_{v}" for v in VERDICT_COLUMNS),
    "oracle_calls", "final_speed", "mean_speed", "wall_s",
)
BOOL_COLUMNS = ("collided", "satisfied", "feasible_start")
INT_COLUMNS = ("steps", "oracle_calls", *(f"verdict_{v}" for v in VERDICT_COLUMNS))
TIMING_COLUMNS = ("latency_median_ms", "latency_p95_ms", "latency_max_ms", "wall_s")
"""Columns that depend on the machine and its load, not on (config, seed)."""


def setting_columns() -> list[str]:
    """One column per flat scenario setting (:data:`scenarios.settings.FLAT`, in its order)
    but ``adversary``, a key column."""
    from scenarios.settings import FLAT

    return [key for key in FLAT if key != "adversary"]


def columns(grid_keys: Sequence[str] = ()) -> list[str]:
    """The ``results.csv`` header (the same for every sweep: the grid keys are settings)."""
    return [*KEY_COLUMNS, *setting_columns(), "status", "error", "trajectory",
            *SUMMARY_COLUMNS]


def episode_key(row: dict) -> tuple[str, ...]:
    """The resume key of a row or task: the parameters and every setting."""
    skip = {"status", "error", "trajectory", *SUMMARY_COLUMNS}
    return tuple(f"{k}={row[k]}" for k in row if k not in skip)


def cell(x) -> str:
    """A value as its results.csv cell (floats by ``repr``: they read back exactly)."""
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return repr(x)
    return "" if x is None else str(x)


def setting_params(scenario) -> dict[str, str]:
    """Every setting of ``scenario`` as its results.csv cell."""
    return {k: cell(getattr(scenario, k)) for k in setting_columns()}
