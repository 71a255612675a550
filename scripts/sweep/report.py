"""``report.md`` (safety rate, robustness, min gap and latency per group, what the steps rest
on -- certified and fallback steps, infeasible starts, non-reproducible episodes --, the failed
episodes, the worst one, the command that produced it), ``groups.csv`` (the same per-group
figures, one row per group) and the plots ``outcome.png``, ``steps.png`` and ``latency.png``
(:mod:`scripts.plots.sweep`)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from scripts.sweep.plan import Plan
from scripts.sweep.schema import LANE_CHANGE, VERDICT_COLUMNS, cell
from scripts.sweep.stats import (
    count,
    group_stats,
    is_infeasible_start,
    is_reproducible,
    is_safe,
    latency_by_label,
    num,
    steps_of,
)

#: The columns of ``groups.csv`` after the group's controller, adversary and grid point.
GROUP_COLUMNS = ("episodes", "failed", "completed", "safe", "safety_rate", "collisions",
                 "steps", "certified_steps", "certified_rate", "fallback_steps",
                 "fallback_episodes", "infeasible_starts", "not_reproducible",
                 "clock_bound_steps", *(f"steps_{v}" for v in VERDICT_COLUMNS), "rho_min",
                 "rho_median", "min_gap", "lat_median", "lat_p95_max")
#: A lane-change sweep's further columns of ``groups.csv`` (:mod:`scripts.sweep.stats`).
LANE_CHANGE_GROUP_COLUMNS = ("lane_changed", "lane_changed_in_time", "lane_change_time_median",
                             "violations", "violation_steps", "assumption_broken_steps",
                             "min_abs_s1")
#: How many episodes report.md names per kind of problem (all are in results.csv).
NAMED = 10


def _fmt(x: float, fmt: str = ".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def write_report(plan: Plan, rows: list[dict], out: Path, *, command: str | None = None,
                 others: int = 0) -> list[Path]:
    """``report.md``, ``groups.csv``, ``outcome.png``, ``steps.png`` and ``latency.png`` for
    the plan's rows."""
    from scripts.plots.sweep import plot_latency, plot_outcome, plot_steps

    stats = group_stats(plan, rows)
    ok = [r for r in rows if r["status"] == "ok"]
    lines = [f"# Sweep: {plan.scenario_name}", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += _summary(plan, rows, ok) + _table(plan, stats) + _steps_table(plan, stats)
    if plan.kind == LANE_CHANGE:
        lines += _lane_change_table(plan, stats)
    lines += _uncertified(plan, ok) + _failures(plan, rows) + _worst(ok)
    if others:
        lines += ["", f"results.csv also holds {others} rows of other configurations "
                  "(another --set, seeds or grid), not in this report."]
    lines += ["", "Files: `groups.csv` (the tables above, one row per group), `outcome.png` "
              "(safety rate by adversary and grid point; in each cell the median robustness, "
              "the certified share of the steps and any fallback steps, infeasible starts and "
              "non-reproducible episodes), `steps.png` (what every step rested on, per group), "
              "`latency.png` (episodes' median step latency).", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, write_groups(plan, stats, out / "groups.csv"),
            *plot_outcome(plan, stats, out / "outcome.png"),
            *plot_steps(plan, stats, out / "steps.png"),
            *plot_latency(plan, latency_by_label(plan, ok), len(ok), out / "latency.png")]


def write_groups(plan: Plan, stats: list[dict], path: Path) -> Path:
    """``groups.csv``: one row per group (controller, adversary, grid point) with the figures
    of :func:`scripts.sweep.stats.group_stats` (empty where there is no completed episode)."""
    cols = (*GROUP_COLUMNS, *LANE_CHANGE_GROUP_COLUMNS) if plan.kind == LANE_CHANGE \
        else GROUP_COLUMNS
    header = ["controller", "adversary", *plan.grid_keys, *cols]
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh, lineterminator="\n")
        wr.writerow(header)
        for s in stats:
            wr.writerow([s["controller"], s["adversary_name"], *s["point"].values(),
                         *(_cell(s[c]) for c in cols)])
    return path


def _cell(x) -> str:
    return "" if isinstance(x, float) and math.isnan(x) else cell(x)


def _summary(plan: Plan, rows: list[dict], ok: list[dict]) -> list[str]:
    several = len(plan.controllers) > 1
    return [
        f"{len(rows)} episodes ({len(plan.seeds)} seeds x {len(plan.adversaries)} adversaries"
        f" x {math.prod(len(v) for v in plan.grid_values.values())} grid points"
        f"{f' x {len(plan.controllers)} controllers' if several else ''}), "
        f"controller{'s' if several else ''} "
        f"`{plan.controller}`; {len(rows) - len(ok)} failed; "
        f"safe {sum(is_safe(r) for r in ok)} of {len(ok)} completed{_caveat(ok)}.", "",
        *_rests_on(ok), "",
        "Safety rate: fraction of completed episodes that satisfied phi at every step without "
        "a collision. Robustness: min over the run of rho(phi, t) [m or m/s]. Latency: per-step "
        "controller latency; median of the episodes' medians, and the largest episode p95. "
        "Certified: steps with an exact certificate (`rhsim audit` re-checks them); fallback: "
        "steps that played the uncertified safe action because no tier was certified; an "
        "infeasible start: nothing certified at step 0; not reproducible: the wall-clock "
        "guard changed the outcome of a step (the episode may differ on another machine).", "",
    ]


def _caveat(ok: list[dict]) -> str:
    """What the headline's safe count does not say: the completed episodes that started
    infeasible, fell back or are not reproducible (empty when none did)."""
    bits = [f"{_n(sum(is_infeasible_start(r) for r in ok), 'infeasible start')}",
            f"{sum(count(r, 'verdict_fallback') > 0 for r in ok)} with fallback steps",
            f"{sum(not is_reproducible(r) for r in ok)} not reproducible"]
    flagged = any(is_infeasible_start(r) or count(r, "verdict_fallback")
                  or not is_reproducible(r) for r in ok)
    return f" (but {', '.join(bits)})" if flagged else ""


def _rests_on(ok: list[dict]) -> list[str]:
    """One line: how many completed episodes were certified at every step, and what the
    others rest on."""
    if not ok:
        return ["No completed episode."]
    steps = sum(steps_of(r) for r in ok)
    cert = sum(count(r, "certified_steps") for r in ok)
    every = sum(count(r, "certified_steps") == steps_of(r) for r in ok)
    fb = [r for r in ok if count(r, "verdict_fallback")]
    inf = sum(is_infeasible_start(r) for r in ok)
    nrep = sum(not is_reproducible(r) for r in ok)
    n_fb = sum(count(r, "verdict_fallback") for r in fb)
    baseline = sum(count(r, "verdict_idm") + count(r, "verdict_user") for r in ok)
    by = f" (of the {steps}, {baseline} were the IDM baseline's or user code's, which are " \
        "never certified)" if baseline else ""
    return [f"Certified {cert} of {steps} steps{by}; every step certified in {every} of "
            f"{len(ok)} completed episodes. Fallback (uncertified) {_n(n_fb, 'step')} "
            f"in {_n(len(fb), 'episode')}; {_n(inf, 'infeasible start')}; "
            f"{_n(nrep, 'episode')} not reproducible (wall-clock guard)."]


def _n(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _group_table(plan: Plan, stats: list[dict], cols: list[str], cells) -> list[str]:
    """A markdown table with a row per group: its name and grid point (left-aligned), then
    ``cols`` (right-aligned), the cells of a group ``cells(s)``."""
    head = ["adversary" if len(plan.controllers) <= 1 else "controller vs adversary",
            *plan.grid_keys, *cols]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] * (1 + len(plan.grid_keys)) + ["---:"] * len(cols)) + "|"]
    return lines + ["| " + " | ".join([s["adversary"], *s["point"].values(), *cells(s)]) + " |"
                    for s in stats]


def _table(plan: Plan, stats: list[dict]) -> list[str]:
    return _group_table(
        plan, stats, ["episodes", "failed", "safety rate", "collisions", "robustness min",
                      "robustness median", "min gap [m]", "latency median [ms]",
                      "latency max p95 [ms]"],
        lambda s: [str(s["episodes"]), str(s["failed"]), _fmt(s["safety_rate"], ".0%"),
                   str(s["collisions"]), _fmt(s["rho_min"]), _fmt(s["rho_median"]),
                   _fmt(s["min_gap"]), _fmt(s["lat_median"]), _fmt(s["lat_p95_max"])])


def _steps_table(plan: Plan, stats: list[dict]) -> list[str]:
    """Per group: what the completed episodes' steps rest on."""
    def cells(s):
        rate = "" if math.isnan(s["certified_rate"]) else f" ({s['certified_rate']:.0%})"
        return [str(s["completed"]), str(s["steps"]), f"{s['certified_steps']}{rate}",
                str(s["fallback_steps"]), str(s["fallback_episodes"]),
                str(s["infeasible_starts"]), str(s["not_reproducible"]),
                str(s["clock_bound_steps"])]

    return ["", "### What the steps rest on", "", *_group_table(
        plan, stats, ["completed", "steps", "certified steps", "fallback steps",
                      "episodes with fallback", "infeasible starts", "not reproducible",
                      "clock-bound steps"], cells)]


def _lane_change_table(plan: Plan, stats: list[dict]) -> list[str]:
    """Per group: the lane change's outcome (:func:`scripts.sweep.stats._lane_change_stats`)."""
    return ["", "### The lane change", "",
            "Lane changed: the ego's body wholly in lane 1 at the end, phi held and no "
            "collision; in time: by change_by; time: when the body was first wholly in lane 1, "
            "median over the episodes that changed lane. Violations: episodes whose phi "
            "robustness was negative at some state (and how many states). Assumption broken: "
            "certified steps whose executed disturbance broke the assumption they were "
            "certified under (their certificates do not cover what happened).", "",
            *_group_table(
                plan, stats, ["completed", "lane changed", "in time", "time median [s]",
                              "collisions", "violations (states)", "assumption broken steps",
                              "min abs s1 in lane 1 [m]"],
                lambda s: [str(s["completed"]), str(s["lane_changed"]),
                           str(s["lane_changed_in_time"]), _fmt(s["lane_change_time_median"]),
                           str(s["collisions"]), f"{s['violations']} ({s['violation_steps']})",
                           str(s["assumption_broken_steps"]), _fmt(s["min_abs_s1"])])]


def _uncertified(plan: Plan, ok: list[dict]) -> list[str]:
    """The completed episodes that started infeasible, had fallback steps or are not
    reproducible, each with what it rests on (the first :data:`NAMED`; all are in
    results.csv)."""
    rs = [r for r in ok if is_infeasible_start(r) or count(r, "verdict_fallback")
          or not is_reproducible(r)]
    if not rs:
        return []
    lines = ["", f"Episodes with an infeasible start, fallback steps or not reproducible: "
             f"{len(rs)}" + (f" (the first {NAMED})" if len(rs) > NAMED else "") + ".", ""]
    return lines + [f"- {_episode(plan, r)}" for r in rs[:NAMED]]


def _episode(plan: Plan, r: dict) -> str:
    """An episode named in report.md: seed, controller, adversary, grid point, what its
    steps rest on."""
    where = ", ".join(f"{k}={r[k]}" for k in plan.grid_keys)
    flags = (["infeasible start"] if is_infeasible_start(r) else []) + [
        f"{r['certified_steps']} of {steps_of(r)} steps certified",
        f"{r['verdict_fallback']} fallback"]
    if not is_reproducible(r):
        flags.append(f"not reproducible ({r['clock_bound_steps']} clock-bound steps)")
    return (f"seed {r['seed']}, `{r['controller']}` vs `{r['adversary']}`"
            + (f", {where}" if where else "") + ": " + ", ".join(flags))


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
