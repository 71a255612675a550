"""The figure of a closed-loop run (the animation: :mod:`scripts.plots.animation`).

:func:`plot_trajectory` draws four stacked panels sharing the time axis [s] from the rows of a
run's ``trajectory.csv`` (:data:`scenarios.episode.CSV_COLUMNS`) and its ``summary.json``:

1. the gap to the lead [m] with the spec's safe distance ``d_safe`` (the region below it
   shaded as unsafe);
2. the speeds of the ego ``v`` and of the lead ``vl`` [m/s] with ``v_max`` (phi's speed limit)
   and ``v_target`` (the goal);
3. the accelerations ``u`` (ego) and ``w`` (lead) [m/s^2], drawn as held over each policy step,
   with the ego's bounds ``[a_min, a_max]`` (and the lead's when they differ); the lead's input
   is drawn dashed with a marker per step, on top, so it stays visible on a bound;
4. the robustness: ``rho(phi, t)`` of each state (``phi`` re-parsed from the summary) and the
   run's robustness so far (the ``robustness_so_far`` column), 0 marked.

A cut-in (``summary["cut_in_time"]``, the first state of the cut-in car as the lead) is a
vertical line on every panel.

Steps whose control came from anything but a dominant plan (``fallback``, ``shifted`` or
``reactive``, see :mod:`mpc.loop`) are shaded across all panels, one colour per verdict.
matplotlib runs with the Agg backend (no display needed).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from scripts.plots import lateral
from synth.errors import ProblemError

#: Verdicts marked on the plot, with their colours (dominant and idm steps are not marked).
MARKED_VERDICTS = {"fallback": "#d62728", "shifted": "#ff7f0e", "reactive": "#9467bd"}
REQUIRED_COLUMNS = ("k", "time", "gap", "v", "vl", "u", "w", "verdict")


# ============================================================================ data


def read_trajectory(source: str | Path | Iterable[Mapping[str, str]]) -> dict[str, np.ndarray]:
    """The columns of a ``trajectory.csv`` (a path or an iterable of row dicts) as arrays.

    Returns
    -------
    dict
        ``time, gap, v, vl`` of shape (N+1,) (the last row is the final state); ``u, w`` of
        shape (N,) [m/s^2]; ``verdict`` a list of N strings; ``latency_ms`` (N,) (NaN where
        absent).

    Raises
    ------
    ProblemError
        A missing column, a non-numeric value, or no rows.
    """
    where = str(source) if isinstance(source, (str, Path)) else "trajectory rows"
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise ProblemError(f"{path} not found (a run directory has trajectory.csv, "
                               "written by `rhsim run`)")
        from synth.validate import read_text_file

        text = read_text_file(path, "trajectory (CSV)", limit=1 << 28)
        try:
            rows = list(csv.DictReader(io.StringIO(text, newline="")))
            header = rows[0].keys() if rows else next(csv.reader(io.StringIO(text)), [])
        except csv.Error as exc:
            raise ProblemError(f"{path}: not a valid CSV file: {exc}") from None
    else:
        rows = [dict(r) for r in source]
        header = rows[0].keys() if rows else ()
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ProblemError(f"{where}: missing column(s) {', '.join(missing)}; expected "
                           f"{', '.join(REQUIRED_COLUMNS)}")
    if len(rows) < 2:
        raise ProblemError(f"{where}: needs at least one step and the final state, "
                           f"got {len(rows)} row(s)")
    steps, final = rows[:-1], rows[-1]

    def num(row, col, line):
        text = row.get(col)
        try:
            return float(text)
        except (TypeError, ValueError):
            raise ProblemError(f"{where}: line {line}: column {col!r} is not a number: "
                               f"{text!r}") from None

    out = {c: np.array([num(r, c, i + 2) for i, r in enumerate(rows)])
           for c in ("time", "gap", "v", "vl")}
    for c in ("u", "w"):
        out[c] = np.array([num(r, c, i + 2) for i, r in enumerate(steps)])
    out["verdict"] = [r.get("verdict") or "" for r in steps]
    out["latency_ms"] = np.array([_maybe(r.get("latency_ms")) for r in steps])
    if "robustness_so_far" in header:
        out["robustness_so_far"] = np.array([_maybe(r.get("robustness_so_far")) for r in steps])
    if any((final.get(c) or "") != "" for c in ("u", "w")):
        raise ProblemError(f"{where}: the last row must be the final state (empty u and w)")
    if np.any(np.diff(out["time"]) <= 0):
        raise ProblemError(f"{where}: column 'time' must increase")
    return out


def _step_robustness(phi_text, tr) -> np.ndarray | None:
    """``rho(phi, t)`` for every recorded state (the inputs of the final state padded with the
    last ones, as the run does), or None when there is no readable ``phi``."""
    if not isinstance(phi_text, str) or not len(tr["u"]):
        return None
    import synth

    try:
        phi = synth.parse(phi_text)
        trace = {"gap": tr["gap"], "v": tr["v"], "vl": tr["vl"],
                 "a": np.append(tr["u"], tr["u"][-1]), "al": np.append(tr["w"], tr["w"][-1])}
        return np.asarray(synth.robustness_trace(phi, trace), dtype=float)
    except (synth.SynthError, ValueError, KeyError):
        return None


def _maybe(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _spans(flags: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in ``flags`` as half-open index ranges ``[a, b)``."""
    spans, start = [], None
    for i, f in enumerate(flags):
        if f and start is None:
            start = i
        elif not f and start is not None:
            spans.append((start, i))
            start = None
    if start is not None:
        spans.append((start, len(flags)))
    return spans


def outcome_text(summary: Mapping) -> str:
    """One phrase for the outcome of a run: collision, violation or satisfied."""
    if summary.get("collided"):
        return "COLLISION"
    rho = summary.get("robustness")
    if rho is not None and rho < 0:
        return "spec violated"
    return "spec satisfied"


# ============================================================================ figures


def plot_trajectory(source, summary: Mapping, out_png: str | Path, *, dpi: int = 100) -> Path:
    """Draw the four-panel trajectory figure of a run into ``out_png`` (~1600x1250 px).

    Parameters
    ----------
    source : path or iterable of row dicts
        The run's ``trajectory.csv`` (see :func:`read_trajectory`).
    summary : mapping
        The run's summary (``summary.json``): ``config`` gives ``d_safe``, ``v_max``,
        ``v_target``, ``a_min``, ``a_max``, ``al_min``, ``al_max``; the title uses
        ``scenario``, ``seed``, ``adversary``, ``controller``, ``collided``, ``robustness``.
    out_png : path
        The PNG written (parent directories are created).
    """
    if lateral.has_lateral(source):  # a lane-change run: its top view (scripts.plots.lateral)
        return lateral.plot_lane_change(source, summary, out_png, dpi=dpi)
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    tr = read_trajectory(source)
    cfg = dict(summary.get("config") or {})
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(4, 1, sharex=True, figsize=(16, 12.5), dpi=dpi,
                                 gridspec_kw={"height_ratios": [1.15, 1, 1, 0.9]})
        ax_gap, ax_v, ax_a, ax_r = axes
        d_max = _gap_panel(ax_gap, tr, cfg, summary)
        _speed_panel(ax_v, tr, cfg, d_max)
        _acceleration_panel(ax_a, tr, cfg)
        _robustness_panel(ax_r, tr, summary)
        _mark_cut_in(axes, summary)
        handles = _mark_verdicts(axes, tr)
        _legends(axes, ax_a, handles)
        fig.suptitle(_title(summary), fontsize=16, fontweight="bold", x=0.01, ha="left")
        sub = _subtitle(summary, tr, summary.get("phi"))
        fig.text(0.01, 0.94, sub, fontsize=12, ha="left", va="top", color="#444444",
                 linespacing=1.5)
        fig.tight_layout(rect=(0, 0, 1, 0.915 if "\n" in sub else 0.93))
        out = Path(out_png)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
        plt.close(fig)
    return out


_RC = {"font.size": 13, "axes.titlesize": 14, "axes.labelsize": 13, "legend.fontsize": 11,
       "xtick.labelsize": 11, "ytick.labelsize": 11, "axes.spines.top": False,
       "axes.spines.right": False}


def _step(tr) -> float:
    """The policy period [s]."""
    return float(np.median(np.diff(tr["time"])))


def _gap_panel(ax, tr, cfg: Mapping, summary: Mapping) -> float:
    """The gap with ``d_safe`` (and the platoon's ``d_max``), the min gap and a collision;
    returns ``d_max`` (0 when there is none)."""
    t = tr["time"]
    ax.plot(t, tr["gap"], color="#1f77b4", lw=2.2, label="gap")
    d_safe = cfg.get("d_safe")
    if d_safe is not None:
        ax.axhline(d_safe, color="#d62728", ls="--", lw=1.6, label=f"d_safe = {d_safe:g} m")
        lo = min(0.0, float(np.min(tr["gap"])))
        ax.axhspan(lo - 100.0, d_safe, facecolor="none", edgecolor="#7f7f7f",
                   hatch="///", alpha=0.35, lw=0, label="gap < d_safe")
    d_max = cfg.get("d_max") or 0.0
    if d_max > 0:  # platoon: the band's top
        ax.axhline(d_max, color="#d62728", ls="--", lw=1.6, label=f"d_max = {d_max:g} m")
        ax.axhspan(d_max, d_max + 100.0, facecolor="none", edgecolor="#7f7f7f",
                   hatch="\\\\\\", alpha=0.35, lw=0, label="gap > d_max")
    i_min = int(np.argmin(tr["gap"]))
    ax.plot(t[i_min], tr["gap"][i_min], "v", color="#1f77b4", ms=10, clip_on=False,
            zorder=5, label=f"min gap {tr['gap'][i_min]:.2f} m")
    if summary.get("collided"):
        ax.plot(t[-1], tr["gap"][-1], "X", color="black", ms=14, clip_on=False,
                zorder=6, label="collision")
    top = max(float(np.max(tr["gap"])), d_max)
    bottom = min(0.0, float(np.min(tr["gap"])))
    ax.set_ylim(bottom - 0.05 * (top - bottom + 1), top + 0.08 * (top - bottom + 1))
    ax.set_ylabel("gap [m]")
    return d_max


def _speed_panel(ax, tr, cfg: Mapping, d_max: float) -> None:
    t = tr["time"]
    ax.plot(t, tr["v"], color="#2ca02c", lw=2.2, label="ego v")
    ax.plot(t, tr["vl"], color="#1f77b4", lw=2.2, label="lead vl")
    if cfg.get("v_max") is not None:
        ax.axhline(cfg["v_max"], color="#d62728", ls="--", lw=1.6,
                   label=f"v_max = {cfg['v_max']:g} m/s")
    if cfg.get("v_target") is not None and not d_max:  # platoon: no speed goal
        ax.axhline(cfg["v_target"], color="#7f7f7f", ls=":", lw=1.8,
                   label=f"v_target = {cfg['v_target']:g} m/s")
    ax.set_ylabel("speed [m/s]")
    vs = np.concatenate([tr["v"], tr["vl"], [cfg.get("v_max", 0.0)]])
    ax.set_ylim(min(0.0, float(np.min(vs))) - 1.0, float(np.max(vs)) + 2.0)


def _acceleration_panel(ax, tr, cfg: Mapping) -> None:
    """The accelerations held over each step, with the ego's (and the lead's) bounds."""
    t, n = tr["time"], len(tr["u"])
    if n:
        ax.step(t[: n + 1], np.append(tr["u"], tr["u"][-1]), where="post",
                color="#2ca02c", lw=2.2, label="ego u", zorder=3)
        # the lead on top, dashed, with a marker per step: visible on a bound or on u
        ax.step(t[: n + 1], np.append(tr["w"], tr["w"][-1]), where="post",
                color="#1f77b4", lw=2.0, ls=(0, (5, 3)), label="lead w", zorder=4)
        ax.plot(t[:n] + _step(tr) / 2, tr["w"], "o", color="#1f77b4", ms=3.5, zorder=5)
    a_lo, a_hi = cfg.get("a_min"), cfg.get("a_max")
    if a_lo is not None and a_hi is not None:
        ax.axhline(a_lo, color="#d62728", ls=":", lw=1.3, alpha=0.8, zorder=1,
                   label=f"ego bounds [{a_lo:g}, {a_hi:g}]")
        ax.axhline(a_hi, color="#d62728", ls=":", lw=1.3, alpha=0.8, zorder=1)
    al_lo, al_hi = cfg.get("al_min"), cfg.get("al_max")
    if al_lo is not None and al_hi is not None and (al_lo, al_hi) != (a_lo, a_hi):
        ax.axhline(al_lo, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1,
                   label=f"lead bounds [{al_lo:g}, {al_hi:g}]")
        ax.axhline(al_hi, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1)
    ax.axhline(0.0, color="black", lw=0.6, alpha=0.5)
    lims = [x for x in (a_lo, a_hi, al_lo, al_hi) if x is not None]
    lims += [float(np.min(tr["u"], initial=0)), float(np.max(tr["u"], initial=0)),
             float(np.min(tr["w"], initial=0)), float(np.max(tr["w"], initial=0))]
    ax.set_ylim(min(lims) - 0.8, max(lims) + 0.8)
    ax.set_ylabel("acceleration [m/s$^2$]")


def _robustness_panel(ax, tr, summary: Mapping) -> None:
    """``rho(phi, t)`` of each state and the run's robustness so far, 0 marked."""
    t, n = tr["time"], len(tr["u"])
    rho_t = _step_robustness(summary.get("phi"), tr)
    if rho_t is not None:  # a temporal phi is decided only where its window fits in the run
        ax.plot(t[:len(rho_t)], rho_t, color="#8c564b", lw=1.6, alpha=0.9, label="rho(phi, t)")
    so_far = tr.get("robustness_so_far")
    if so_far is not None and np.any(np.isfinite(so_far)):
        ax.plot(t[1:n + 1], so_far, color="black", lw=2.2, label="robustness so far")
    ax.axhline(0.0, color="#d62728", ls="--", lw=1.4, label="0 (phi violated below)")
    ax.set_ylabel("robustness")
    ax.set_xlabel("time [s]")
    ax.set_xlim(t[0], t[-1])


def _mark_cut_in(axes, summary: Mapping) -> None:
    t_cut = summary.get("cut_in_time")
    if isinstance(t_cut, (int, float)) and not isinstance(t_cut, bool):
        for ax in axes:
            ax.axvline(t_cut, color="#9467bd", lw=2.0, ls="-.", zorder=2,
                       label=f"cut-in (t = {t_cut:.1f} s)" if ax is axes[0] else None)


def _mark_verdicts(axes, tr) -> list:
    """Shade the steps of each marked verdict on every panel; the legend handles."""
    from matplotlib.patches import Patch

    t, T = tr["time"], _step(tr)
    verdicts = np.array(tr["verdict"], dtype=object)
    handles = []
    for name, color in MARKED_VERDICTS.items():
        flags = verdicts == name
        count = int(np.sum(flags))
        if not count:
            continue
        for a, b in _spans(flags):
            for ax in axes:
                ax.axvspan(t[a], t[a] + (b - a) * T, color=color, alpha=0.16, lw=0)
        handles.append(Patch(color=color, alpha=0.35,
                             label=f"{name} step{'s' if count != 1 else ''} ({count})"))
    return handles


def _legends(axes, ax_a, handles: list) -> None:
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                  borderaxespad=0.0)
    if handles:
        ax_a.legend(handles=ax_a.get_legend_handles_labels()[0] + handles,
                    loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                    borderaxespad=0.0)


def _title(summary: Mapping) -> str:
    parts = [str(summary.get("scenario", "run")), f"seed {summary.get('seed', '?')}",
             f"adversary {summary.get('adversary', '?')}",
             f"controller {summary.get('controller', '?')}"]
    rho = summary.get("robustness")
    rho_txt = "" if rho is None else f",  robustness {float(rho) + 0.0:.3g}"
    return "  ·  ".join(parts) + f"  —  {outcome_text(summary)}{rho_txt}"


def _subtitle(summary: Mapping, tr, phi) -> str:
    bits = []
    if phi:
        bits.append(f"G( {phi} )")
    cfg = summary.get("config") or {}
    if summary.get("controller", "rhc") == "rhc" and cfg.get("horizon") is not None:
        bits.append(f"H = {cfg['horizon']}, eps = {cfg.get('eps', '?')}, "
                    f"method {cfg.get('method', '?')}")
    lat = tr["latency_ms"]
    if np.any(np.isfinite(lat)):
        bits.append(f"step latency median {np.nanmedian(lat):.0f} ms, "
                    f"max {np.nanmax(lat):.0f} ms")
    text = "    |    ".join(bits)
    if summary.get("feasible_start") is False:
        text += "\nno safe controller exists from the start state: the ego fell back to braking"
    return text
