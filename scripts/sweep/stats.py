"""The figures of a sweep's report: per group (controller and adversary, grid point) the
counts, the safety rate, robustness, gap and latency of its completed episodes."""

from __future__ import annotations

import itertools
import math
import statistics

from scripts.sweep.plan import Plan


def num(row: dict, col: str) -> float:
    """A numeric cell of a row (NaN when empty)."""
    v = row.get(col, "")
    return float(v) if v not in ("", None) else math.nan


def is_safe(row: dict) -> bool:
    """phi held at every step and nothing collided."""
    return row["satisfied"] == "True" and row["collided"] == "False"


def group_stats(plan: Plan, rows: list[dict]) -> list[dict]:
    """Per (adversary, grid point): counts, safety rate, robustness, gap, latency."""
    groups: dict[tuple, list[dict]] = {}
    for label in plan.labels:
        for point in itertools.product(*(plan.grid_values[k] for k in plan.grid_keys)):
            groups[(label, *point)] = []
    for r in rows:
        groups.setdefault((plan.label(r["controller"], r["adversary"]),
                           *(r[k] for k in plan.grid_keys)), []).append(r)
    return [_stats(plan, adv, point, rs) for (adv, *point), rs in groups.items()]


def _stats(plan: Plan, adv: str, point: list[str], rs: list[dict]) -> dict:
    ok = [r for r in rs if r["status"] == "ok"]
    rho = [num(r, "robustness") for r in ok]
    return {
        "adversary": adv, "point": dict(zip(plan.grid_keys, point, strict=True)),
        "episodes": len(rs), "failed": len(rs) - len(ok),
        "safety_rate": sum(is_safe(r) for r in ok) / len(ok) if ok else math.nan,
        "collisions": sum(r["collided"] == "True" for r in ok),
        "rho_min": min(rho) if ok else math.nan,
        "rho_median": statistics.median(rho) if ok else math.nan,
        "min_gap": min(num(r, "min_gap") for r in ok) if ok else math.nan,
        "lat_median": statistics.median(num(r, "latency_median_ms") for r in ok)
        if ok else math.nan,
        "lat_p95_max": max(num(r, "latency_p95_ms") for r in ok) if ok else math.nan,
    }


def latency_by_label(plan: Plan, ok: list[dict]) -> list[list[float]]:
    """The completed episodes' median step latencies [ms], one list per label of the plan."""
    return [[num(r, "latency_median_ms") for r in ok
             if plan.label(r["controller"], r["adversary"]) == a] for a in plan.labels]
