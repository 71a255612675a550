"""``report.md`` (safety rate, robustness, min gap and latency per group, the failed
episodes, the worst one, the command that produced it) and the plots ``outcome.png`` and
``latency.png`` (:mod:`scripts.plots.sweep`)."""

from __future__ import annotations

import math
from pathlib import Path

from scripts.sweep.plan import Plan
from scripts.sweep.stats import group_stats, is_safe, latency_by_label, num


def _fmt(x: float, fmt: str = ".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def write_report(plan: Plan, rows: list[dict], out: Path, *, command: str | None = None,
                 others: int = 0) -> list[Path]:
    """``report.md``, ``outcome.png`` and ``latency.png`` for the plan's rows."""
    from scripts.plots.sweep import plot_latency, plot_outcome

    stats = group_stats(plan, rows)
    ok = [r for r in rows if r["status"] == "ok"]
    lines = [f"# Sweep: {plan.scenario_name}", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += _summary(plan, rows, ok) + _table(plan, stats) + _failures(plan, rows)
    lines += _worst(ok)
    if others:
        lines += ["", f"results.csv also holds {others} rows of other configurations "
                  "(another --set, seeds or grid), not in this report."]
    lines += ["", "Plots: `outcome.png` (safety rate by adversary and grid point, median "
              "robustness in each cell), `latency.png` (episodes' median step latency).", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, *plot_outcome(plan, stats, out / "outcome.png"),
            *plot_latency(plan, latency_by_label(plan, ok), len(ok), out / "latency.png")]


def _summary(plan: Plan, rows: list[dict], ok: list[dict]) -> list[str]:
    several = len(plan.controllers) > 1
    return [
        f"{len(rows)} episodes ({len(plan.seeds)} seeds x {len(plan.adversaries)} adversaries"
        f" x {math.prod(len(v) for v in plan.grid_values.values())} grid points"
        f"{f' x {len(plan.controllers)} controllers' if several else ''}), "
        f"controller{'s' if several else ''} "
        f"`{plan.controller}`; {len(rows) - len(ok)} failed; "
        f"safe {sum(is_safe(r) for r in ok)} of {len(ok)} completed.", "",
        "Safety rate: fraction of completed episodes that satisfied phi at every step without "
        "a collision. Robustness: min over the run of rho(phi, t) [m or m/s]. Latency: per-step "
        "controller latency; median of the episodes' medians, and the largest episode p95.", "",
    ]


def _table(plan: Plan, stats: list[dict]) -> list[str]:
    head = ["adversary" if len(plan.controllers) <= 1 else "controller vs adversary",
            *plan.grid_keys, "episodes", "failed", "safety rate", "collisions",
            "robustness min", "robustness median", "min gap [m]", "latency median [ms]",
            "latency max p95 [ms]"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] * (1 + len(plan.grid_keys)) + ["---:"] * 9) + "|"]
    for s in stats:
        cells = [s["adversary"], *s["point"].values(), str(s["episodes"]), str(s["failed"]),
                 _fmt(s["safety_rate"], ".0%"), str(s["collisions"]), _fmt(s["rho_min"]),
                 _fmt(s["rho_median"]), _fmt(s["min_gap"]), _fmt(s["lat_median"]),
                 _fmt(s["lat_p95_max"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _failures(plan: Plan, rows: list[dict]) -> list[str]:
    """The failed episodes grouped by their error, with the first of each."""
    fails = [r for r in rows if r["status"] != "ok"]
    if not fails:
        return []
    by_error: dict[str, list[dict]] = {}
    for r in fails:
        by_error.setdefault(r["error"], []).append(r)
    lines = ["", "## Failed episodes", "", "Re-running the command retries them.", "",
             "| error | episodes | first (seed, adversary" +
             "".join(f", {k}" for k in plan.grid_keys) + ") |", "|---|---:|---|"]
    for err, rs in by_error.items():
        r = rs[0]
        first = ", ".join([r["seed"], r["adversary"], *(r[k] for k in plan.grid_keys)])
        lines.append(f"| {err.replace('|', '/')} | {len(rs)} | {first} |")
    return lines


def _worst(ok: list[dict]) -> list[str]:
    """The least robust completed episode, and how to redraw it."""
    worst = min(ok, key=lambda r: num(r, "robustness"), default=None)
    if worst is None:
        return []
    return ["", f"Worst episode: seed {worst['seed']}, controller `{worst['controller']}`,"
            f" adversary `{worst['adversary']}`, robustness {_fmt(num(worst, 'robustness'))}"
            + (f"; redraw it with `rhsim plot {worst['trajectory']}`"
               if worst.get("trajectory") else
               " (run with --keep-trajectories to keep every episode's trajectory)") + "."]
