"""The lane-change run's figure: a top view of the road with the lanes (the ego's path and
car 1's, coloured by time), the lateral offset ``y`` and car 1's offset ``s1`` over time with
the steps' verdicts, and the inputs (acceleration, steering). Drawn by
:func:`scripts.plots.trajectory.plot_trajectory` for a ``trajectory.csv`` with a ``y``
column (:mod:`scenarios.lanechange`)."""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["has_lateral", "plot_lane_change"]

LANE_WIDTH = 4.0  # [m] highway-env's StraightLane.DEFAULT_WIDTH
_VERDICT_COLOURS = {"dominant": "tab:green", "reactive": "tab:blue", "shifted": "tab:orange",
                    "fallback": "tab:red", "idm": "tab:gray"}


def has_lateral(source) -> bool:
    """``source`` is a trajectory.csv path whose header has a ``y`` column."""
    try:
        with Path(source).open(newline="") as fh:
            return "y" in next(csv.reader(fh), [])
    except (OSError, TypeError, UnicodeDecodeError, csv.Error):
        return False  # not readable here: the trajectory reader says what is wrong


def _read(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for col in rows[0]:
        vals = [r[col] for r in rows]
        try:
            out[col] = np.array([float(v) if v != "" else np.nan for v in vals])
        except ValueError:
            out[col] = np.array(vals, dtype=object)
    return out


def plot_lane_change(source, summary: Mapping, out_png: str | Path, *, dpi: int = 100) -> Path:
    """Write the lane-change figure of ``source`` (trajectory.csv) to ``out_png``."""
    from scripts.plots import pyplot, save

    plt = pyplot()
    tr = _read(Path(source))
    t, y, s1, v = tr["time"], tr["y"], tr["s1"], tr["v"]
    x_ego = 50.0 + np.concatenate([[0.0], np.cumsum(v[:-1] * np.diff(t))])  # approx. x
    cfg = summary.get("config", {})
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), gridspec_kw={"height_ratios": [1.3, 1, 1]})
    ax = axes[0]
    x0, x1 = x_ego.min() - 30, x_ego.max() + 40
    ax.axhspan(-LANE_WIDTH / 2, 3 * LANE_WIDTH / 2, color="0.92")
    for yl, style in ((-LANE_WIDTH / 2, "-"), (LANE_WIDTH / 2, "--"), (3 * LANE_WIDTH / 2, "-")):
        ax.axhline(yl, color="0.3", ls=style, lw=1)
    sc = ax.scatter(x_ego, y, c=t, cmap="viridis", s=12, label="ego (centre)")
    ax.scatter(x_ego + s1, np.full_like(s1, LANE_WIDTH), c=t, cmap="viridis", marker="s", s=10,
               alpha=0.5, label="car 1 (lane 1)")
    gap = tr["gap"]
    ax.scatter(x_ego + gap + 5.0, np.zeros_like(gap), c=t, cmap="viridis", marker="^", s=10,
               alpha=0.4, label="lead (lane 0)")
    for k in range(0, len(t), max(1, len(t) // 6)):
        ax.add_patch(plt.Rectangle((x_ego[k] - 2.5, y[k] - 1.0), 5.0, 2.0, fill=False,
                                   ec="tab:green", lw=1))
        ax.add_patch(plt.Rectangle((x_ego[k] + s1[k] - 2.5, LANE_WIDTH - 1.0), 5.0, 2.0,
                                   fill=False, ec="tab:purple", lw=1))
    ax.set_xlim(x0, x1)
    ax.set_ylim(-LANE_WIDTH / 2 - 0.5, 3 * LANE_WIDTH / 2 + 0.5)
    ax.set_xlabel("x [m] (ego's from its speed)")
    ax.set_ylabel("y [m]")
    ax.set_title(_title(summary), fontsize=9)
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    fig.colorbar(sc, ax=ax, label="t [s]", pad=0.01)

    ax = axes[1]
    ax.plot(t, y, color="tab:green", label="y (ego) [m]")
    ax.axhline(LANE_WIDTH / 2, color="0.3", ls="--", lw=1)
    ax.set_ylabel("y [m]")
    ax2 = ax.twinx()
    ax2.plot(t, s1, color="tab:purple", label="s1 = x1 - x [m]")
    d = float(cfg.get("d_safe", 5.0)) + 5.0
    ax2.axhspan(-d, d, color="tab:purple", alpha=0.08)
    ax2.set_ylabel("s1 [m]")
    verd = tr.get("verdict")
    if verd is not None:
        for k, vd in enumerate(verd[:-1]):
            ax.axvspan(t[k], t[k + 1], color=_VERDICT_COLOURS.get(str(vd), "w"), alpha=0.12,
                       lw=0)
    if cfg.get("change_by") is not None:
        ax.axvline(float(cfg["change_by"]), color="k", ls=":", lw=1, label="change_by")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="center right", fontsize=8)

    ax = axes[2]
    ax.step(t[:-1], tr["u"][:-1], where="post", color="tab:blue", label="a [m/s^2]")
    ax.set_ylabel("a [m/s^2]")
    ax.set_xlabel("t [s]")
    ax3 = ax.twinx()
    ax3.step(t[:-1], tr["delta"][:-1], where="post", color="tab:red", label="steering [rad]")
    ax3.set_ylabel("steering [rad]")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    fig.tight_layout()
    return save(fig, out_png, dpi)


def _title(summary: Mapping) -> str:
    verd = summary.get("verdicts", {})
    changed = summary.get("lane_changed")
    when = summary.get("lane_change_time")
    lc = f"lane change at {when:.1f} s" if changed and when is not None else "no lane change"
    return (f"{summary.get('scenario', '')} seed {summary.get('seed', '')}, "
            f"{summary.get('controller', '')} vs {summary.get('adversary', '')}: {lc}; "
            f"collided {summary.get('collided')}, robustness "
            f"{summary.get('robustness', float('nan')):.3g}; "
            + ", ".join(f"{k} {n}" for k, n in verd.items() if n))
