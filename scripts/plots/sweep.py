"""A sweep's plots: ``outcome.png`` (the safety rate as a heat map over one or two grid keys,
each cell annotated with the median robustness, the certified share of the steps and any
fallback steps, infeasible starts and non-reproducible episodes; a bar chart otherwise),
``steps.png`` (per group, what the steps rested on: the share decided by each tier, the
fallback's uncertified steps, with the infeasible starts and non-reproducible episodes
written beside each bar) and ``latency.png`` (a histogram of the episodes' median step
latencies). The figures come from :func:`scripts.sweep.stats.group_stats` and
:func:`scripts.sweep.stats.latency_by_label`."""

from __future__ import annotations

import math
from pathlib import Path

from scripts.plots import pyplot


def cell_text(s: dict) -> str:
    """A group's annotation: its safety rate and median robustness (or why there is none),
    the certified share of its steps, then whatever is not certified: fallback steps
    (``fb3``: 3 steps), infeasible starts (``inf``), non-reproducible episodes (``nr``)."""
    if s["episodes"] == s["failed"]:
        return "failed" if s["episodes"] else "-"
    text = f"{s['safety_rate']:.0%}\nrho {s['rho_median']:.2g}"
    if not math.isnan(s["certified_rate"]):
        text += f"\ncert {s['certified_rate']:.0%}"
    flags = [f"{tag}{s[key]}" for tag, key in (("fb", "fallback_steps"),
                                                  ("inf", "infeasible_starts"),
                                                  ("nr", "not_reproducible")) if s[key]]
    return text + ("\n" + " ".join(flags) if flags else "")


def plot_outcome(plan, stats: list[dict], path: Path) -> list[Path]:
    plt = pyplot()
    keys = plan.grid_keys
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="lightgrey")
    if 1 <= len(keys) <= 2:
        fig = _heat_maps(plt, plan, stats, cmap)
    else:
        fig = _bars(plt, stats, cmap)
    fig.suptitle(f"{plan.scenario_name} ({plan.controller}): safety rate, median robustness",
                 fontsize=10, y=1.04 if 1 <= len(keys) <= 2 else 0.98)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]


def _heat_maps(plt, plan, stats: list[dict], cmap):
    """One grid key: labels x values; two: one panel per label, values x values."""
    import numpy as np

    keys = plan.grid_keys
    by = {(s["adversary"], *s["point"].values()): s for s in stats}
    xs = plan.grid_values[keys[0]]
    if len(keys) == 1:
        panels, ys = [None], plan.labels
        ylabel = "adversary" if len(plan.controllers) <= 1 else "controller vs adversary"
    else:
        panels, ys, ylabel = plan.labels, plan.grid_values[keys[1]], keys[1]
    lines = max(cell_text(s).count("\n") + 1 for s in stats)  # 2 to 4 lines of text a cell
    fig, axes = plt.subplots(1, len(panels), squeeze=False,
                             figsize=(1.2 + 1.2 * len(xs) * len(panels),
                                      1.6 + 0.22 * lines * len(ys)))
    for ax, panel in zip(axes[0], panels, strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                s = by[(y, x) if panel is None else (panel, x, y)]
                grid[i, j] = s["safety_rate"]
                ax.text(j, i, cell_text(s), ha="center", va="center", fontsize=8)
        im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1,
                       aspect="auto", origin="lower")
        ax.set_xticks(range(len(xs)), xs)
        ax.set_yticks(range(len(ys)), ys)
        ax.set_xlabel(keys[0])
        if ax is axes[0][0]:
            ax.set_ylabel(ylabel)
        if panel is not None:
            ax.set_title(panel if len(plan.controllers) > 1 else f"adversary {panel}",
                         fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), label="safety rate", shrink=0.9)
    return fig


def _bars(plt, stats: list[dict], cmap):
    """No grid key, or more than two: one bar per group."""
    labels = [s["adversary"] + "".join(f"\n{k}={v}" for k, v in s["point"].items())
              for s in stats]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(stats) + 1.5), 3.6))
    rates = [0.0 if math.isnan(s["safety_rate"]) else s["safety_rate"] for s in stats]
    bars = ax.bar(range(len(stats)), rates, color=[cmap(r) for r in rates])
    for b, s in zip(bars, stats, strict=True):
        ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 0.02, cell_text(s),
                ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(stats)), labels, fontsize=7)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel("safety rate")
    return fig


#: The step verdicts drawn in steps.png, with their colours (certified tiers green/blue,
#: the uncertified fallback red, uncertified baseline and user steps grey).
STEP_KINDS = (("dominant", "certified: dominant", "#1a9850"),
              ("reactive", "certified: reactive", "#66bd63"),
              ("shifted", "certified: shifted", "#4393c3"),
              ("fallback", "fallback (uncertified)", "#d73027"),
              ("idm", "IDM (uncertified)", "#bababa"),
              ("user", "user controller (uncertified)", "#878787"))


def plot_steps(plan, stats: list[dict], path: Path) -> list[Path]:
    """Per group, a horizontal bar of its completed episodes' steps by verdict (shares of the
    steps, each tier's count in its segment), the infeasible starts and non-reproducible
    episodes written to its right."""
    plt = pyplot()
    labels = [s["adversary"] + "".join(f", {k}={v}" for k, v in s["point"].items())
              for s in stats]
    fig, ax = plt.subplots(figsize=(8.0, 1.3 + 0.38 * len(stats)))
    left = [0.0] * len(stats)
    for kind, name, colour in STEP_KINDS:
        counts = [s[f"steps_{kind}"] for s in stats]
        if not any(counts):
            continue
        share = [c / s["steps"] if s["steps"] else 0.0 for c, s in zip(counts, stats,
                                                                         strict=True)]
        ax.barh(range(len(stats)), share, left=left, color=colour, label=name, height=0.7)
        for i, (c, w) in enumerate(zip(counts, share, strict=True)):
            if c and w >= 0.06:
                ax.text(left[i] + w / 2, i, str(c), ha="center", va="center", fontsize=7)
        left = [a + b for a, b in zip(left, share, strict=True)]
    for i, s in enumerate(stats):
        if not s["completed"]:
            note = "failed" if s["episodes"] else "no episodes"
        else:
            note = f"{s['completed']} episodes: {s['infeasible_starts']} infeasible start, " \
                   f"{s['not_reproducible']} not reproducible"
        ax.text(1.02, i, note, va="center", fontsize=7,
                color="#b2182b" if s["infeasible_starts"] or s["not_reproducible"] else "black")
    ax.set_yticks(range(len(stats)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of the completed episodes' steps")
    height = ax.get_position().height * fig.get_figheight()  # [in] the axes'
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.5 / height), ncol=3,
              frameon=False)
    ax.set_title(f"{plan.scenario_name}: what the steps rested on (completed episodes)",
                 fontsize=9)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]


def plot_latency(plan, data: list[list[float]], n_ok: int, path: Path) -> list[Path]:
    """``data``: per label of the plan, the episodes' median step latencies [ms]."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    allv = [v for d in data for v in d if v > 0]
    if allv:
        lo, hi = min(allv), max(allv)
        bins = np.geomspace(lo / 1.05, hi * 1.05, 25) if hi > lo * 1.2 else 10
        ax.hist([[max(v, lo) for v in d] for d in data], bins=bins, stacked=True,
                label=plan.labels)
        if hi > lo * 1.2:
            ax.set_xscale("log")
        ax.legend(fontsize=7, title="adversary", title_fontsize=7)
    else:
        ax.text(0.5, 0.5, "no completed episodes", ha="center", transform=ax.transAxes)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode median step latency [ms]")
    ax.set_ylabel("episodes")
    ax.set_title(f"{plan.scenario_name} ({plan.controller}): {n_ok} episodes", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]
