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
    "collided", "min_gap", "robustness", "satisfied", "steps", "feasible_start",
    "latency_median_ms", "latency_p95_ms", "latency_max_ms",
    *(f"verdict_{v}" for v in VERDICT_COLUMNS),
    "certified_steps", "reproducible", "clock_bound_steps",
    "oracle_calls", "final_speed", "mean_speed", "wall_s",
)
BOOL_COLUMNS = ("collided", "satisfied", "feasible_start", "reproducible")
INT_COLUMNS = ("steps", "oracle_calls", "certified_steps", "clock_bound_steps",
               *(f"verdict_{v}" for v in VERDICT_COLUMNS))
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
