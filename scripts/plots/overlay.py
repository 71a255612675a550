"""Several runs in one figure (``rhsim plot DIR DIR ...`` or ``rhsim plot SWEEP``): to compare
controllers, horizons and adversaries on the same scenario.

:func:`overlay_figure` draws four stacked panels sharing the time axis [s], one colour per run:
the gap [m], the speeds [m/s] (the ego's solid, the lead's thin and dashed), the ego's
acceleration [m/s^2] held over each step, and the run's robustness so far (the minimum of
``rho(phi, t)`` over the states so far, the ``robustness_so_far`` column). The gap and speed
panels carry the thresholds of the runs' guarantee predicates that read one signal
(:mod:`scripts.plots.predicates`), drawn once per distinct predicate. Each run is one line per
panel, labelled (:func:`run_labels`) from its ``summary.json``: controller, horizon (for the
RHC) and adversary, then whatever else differs between the runs (seed, a setting), with its
robustness and minimum gap in the legend (and its fallback steps, uncertified steps, an
infeasible start or a collision when there are any); a run drawn exactly over an earlier one
says so. Each run's lines carry the matplotlib ``gid``
``"run:I"`` (I its index), so a test can count them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from scripts.plots import predicates, pyplot, save
from scripts.plots.trajectory import read_trajectory

#: Runs whose times, states and inputs all agree within this (m, m/s, m/s^2) are said to
#: drive the same trajectory (the later one is dashed over the earlier).
SAME_ATOL = 1e-6
#: At most this many runs are named in the legend (the rest are counted).
LEGEND_MAX = 16
#: Config entries never used to tell runs apart in a label (they follow from others).
_LABEL_SKIP = {"name", "controller", "adversary", "horizon", "objective", "guarantee",
               "assume"}


def run_labels(summaries: Sequence[Mapping], names: Sequence[str] | None = None) -> list[str]:
    """A short label per run: ``CONTROLLER [H=horizon] vs ADVERSARY``, then the seed,
    scenario and config settings that differ between the runs (``seed 3``, ``eps=0.05``);
    a label still shared by two runs gets the run's folder name from ``names``."""
    def base(s: Mapping) -> str:
        cfg = s.get("config") or {}
        ctrl = str(s.get("controller", "?")).replace("\\", "/").rsplit("/", 1)[-1]
        h = f" H={cfg['horizon']}" if ctrl == "rhc" and cfg.get("horizon") is not None else ""
        return f"{ctrl}{h} vs {s.get('adversary', '?')}"

    labels = [base(s) for s in summaries]
    if len(summaries) > 1:
        for key in ("scenario", "seed"):
            values = [s.get(key) for s in summaries]
            if len({repr(v) for v in values}) > 1:
                labels = [f"{lab}, {key} {v}" for lab, v in zip(labels, values, strict=True)]
        cfgs = [s.get("config") or {} for s in summaries]
        keys = sorted({k for c in cfgs for k in c} - _LABEL_SKIP)
        for k in keys:
            values = [c.get(k) for c in cfgs]
            if len({repr(v) for v in values}) > 1:
                labels = [f"{lab}, {k}={_short(v)}" for lab, v in zip(labels, values,
                                                                      strict=True)]
    if names is not None and len(set(labels)) < len(labels):
        labels = [f"{lab} ({n})" if labels.count(lab) > 1 else lab
                  for lab, n in zip(labels, names, strict=True)]
    return labels


def _short(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def overlay_figure(runs: Sequence[tuple[Mapping, object]], *, names: Sequence[str] | None = None,
                   dpi: int = 100):
    """The overlay of ``runs`` (pairs ``(summary, trajectory source)``, the source as for
    :func:`scripts.plots.trajectory.read_trajectory`) as a matplotlib Figure (the caller
    closes it)."""
    plt = pyplot()
    summaries = [s for s, _ in runs]
    trs = [read_trajectory(src) for _, src in runs]
    labels = run_labels(summaries, names)
    n = len(runs)
    cmap = plt.get_cmap("tab10" if n <= 10 else "viridis")
    colors = [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]
    lw = 2.2 if n <= 6 else 1.4
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(4, 1, sharex=True, figsize=(15, 11), dpi=dpi,
                                 gridspec_kw={"height_ratios": [1.2, 1, 0.9, 1]})
        ax_gap, ax_v, ax_a, ax_r = axes
        for i, (s, tr, lab, c) in enumerate(zip(summaries, trs, labels, colors, strict=True)):
            gid, t, k = f"run:{i}", tr["time"], len(tr["u"])
            twin = next((j for j in range(i) if _same(trs[j], tr, SAME_ATOL)), None)
            legend = f"{i + 1}. {_legend(lab, s, tr)}"
            ls = "-"
            if twin is not None:  # drawn over an earlier run's: say so, and dash it
                exact = _same(trs[twin], tr, 0.0)
                legend += (f"  = run {twin + 1}'s trajectory, exactly" if exact else
                           f"  = run {twin + 1}'s trajectory (within {SAME_ATOL:g})")
                ls = (0, (4, 3))
            ax_gap.plot(t, tr["gap"], color=c, lw=lw, ls=ls, gid=gid, label=legend)
            ax_v.plot(t, tr["v"], color=c, lw=lw, ls=ls, gid=gid)
            ax_v.plot(t, tr["vl"], color=c, lw=1.0, ls=(0, (4, 2)), alpha=0.8, gid=gid + ":lead")
            ax_a.step(t[:k + 1], np.append(tr["u"], tr["u"][-1:]), where="post", color=c,
                      lw=lw * 0.8, ls=ls, gid=gid)
            so_far = tr.get("robustness_so_far")
            if so_far is not None and np.any(np.isfinite(so_far)):
                ax_r.plot(t[1:k + 1], so_far, color=c, lw=lw, ls=ls, gid=gid)
            if s.get("collided"):
                ax_gap.plot(t[-1], tr["gap"][-1], "X", color=c, mec="black", ms=12, zorder=6)
        _thresholds(ax_gap, ax_v, summaries)
        ax_v.plot([], [], color="black", lw=1.0, ls=(0, (4, 2)), label="lead vl (dashed)")
        ax_r.axhline(0.0, color="#d62728", ls="--", lw=1.3, label="0 (violated below)")
        ax_gap.set_ylabel("gap [m]")
        ax_v.set_ylabel("speed [m/s]")
        ax_a.set_ylabel("ego u [m/s$^2$]")
        ax_r.set_ylabel("robustness so far")
        ax_r.set_xlabel("time [s]")
        ax_r.set_xlim(min(float(tr["time"][0]) for tr in trs),
                      max(float(tr["time"][-1]) for tr in trs))
        for ax in axes:
            ax.grid(True, alpha=0.3)
        handles, texts = ax_gap.get_legend_handles_labels()
        runs_h = [(h, t) for h, t in zip(handles, texts, strict=True)
                  if str(h.get_gid()).startswith("run:")]
        other = [(h, t) for h, t in zip(handles, texts, strict=True)
                 if not str(h.get_gid()).startswith("run:")]
        shown = runs_h[:LEGEND_MAX]
        if len(runs_h) > LEGEND_MAX:
            from matplotlib.lines import Line2D

            shown.append((Line2D([], [], color="none"),
                          f"... and {len(runs_h) - LEGEND_MAX} more runs"))
        # the runs' legend under the title, across the figure; the thresholds' at the right
        ncol = 1 if len(shown) <= 4 else 2
        rows = -(-len(shown) // ncol)
        fig.legend(*zip(*shown, strict=True), loc="upper left", bbox_to_anchor=(0.01, 0.955),
                   ncol=ncol, frameon=False, borderaxespad=0.0, fontsize=12)
        if other:
            ax_gap.legend(*zip(*other, strict=True), loc="upper left",
                          bbox_to_anchor=(1.01, 1.0), frameon=False, borderaxespad=0.0)
        for ax in (ax_v, ax_r):
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                          borderaxespad=0.0)
        fig.suptitle(_title(summaries), fontsize=15, fontweight="bold", x=0.01, ha="left")
        fig.tight_layout(rect=(0, 0, 1, 0.95 - 0.022 * rows))
    return fig


def plot_overlay(runs: Sequence[tuple[Mapping, object]], out_png: str | Path, *,
                 names: Sequence[str] | None = None, dpi: int = 100) -> Path:
    """Draw :func:`overlay_figure` into ``out_png`` (~1500x1100 px); returns the path."""
    return save(overlay_figure(runs, names=names, dpi=dpi), out_png, dpi)


_RC = {"font.size": 13, "axes.labelsize": 13, "legend.fontsize": 11, "xtick.labelsize": 11,
       "ytick.labelsize": 11, "axes.spines.top": False, "axes.spines.right": False}


def _legend(label: str, s: Mapping, tr) -> str:
    rho = s.get("robustness")
    bits = [] if rho is None else [f"rho {float(rho) + 0.0:.3f}"]
    bits.append(f"min gap {float(np.min(tr['gap'])):.2f} m")
    verdicts = s.get("verdicts") if isinstance(s.get("verdicts"), Mapping) else {}
    fallback = verdicts.get("fallback")
    if isinstance(fallback, int) and fallback > 0:
        bits.append(f"fallback {fallback}")
    certified, steps = s.get("certified_steps"), len(tr["u"])
    if s.get("controller") == "rhc" and isinstance(certified, int) and certified < steps:
        bits.append(f"certified {certified}/{steps}")
    if s.get("feasible_start") is False:
        bits.append("no safe start found")
    if s.get("collided"):
        bits.append("COLLISION")
    return f"{label}  ({', '.join(bits)})"


def _same(a, b, atol: float) -> bool:
    """True when two runs drove the same trajectory: times, states and inputs equal within
    ``atol`` (0: exactly)."""
    return all(a[c].shape == b[c].shape and np.allclose(a[c], b[c], rtol=0.0, atol=atol)
               for c in ("time", "gap", "v", "vl", "u", "w"))


def _thresholds(ax_gap, ax_v, summaries: Sequence[Mapping]) -> None:
    """The distinct one-signal guarantee predicates of the runs' specs, on gap and speed."""
    import synth

    seen: set[str] = set()
    for s in summaries:
        phi = s.get("phi")
        if not isinstance(phi, str):
            continue
        try:
            atoms = predicates.atoms(phi)
        except synth.SynthError:
            continue
        for a in atoms:
            if a.role != "guarantee" or not a.constant or a.text in seen:
                continue
            ax = {"gap": ax_gap, "v": ax_v}.get(a.signal)
            if ax is None:
                continue
            seen.add(a.text)
            k = float(a.pred.const) / float(dict(a.pred.terms)[a.signal])
            ax.axhline(k, color="#d62728", ls="--", lw=1.3, alpha=0.8, gid="threshold",
                       label=a.text)


def _title(summaries: Sequence[Mapping]) -> str:
    scen = sorted({str(s.get("scenario", "?")) for s in summaries})
    safe = sum(1 for s in summaries if not s.get("collided")
               and (s.get("robustness") is None or s["robustness"] >= 0))
    return (f"{', '.join(scen)}  ·  {len(summaries)} runs overlaid  —  "
            f"{safe} of {len(summaries)} satisfied the spec")
