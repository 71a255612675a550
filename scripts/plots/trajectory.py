"""The figure of a closed-loop run (the animation: :mod:`scripts.plots.animation`; several
runs overlaid: :mod:`scripts.plots.overlay`).

:func:`trajectory_figure` draws five stacked panels sharing the time axis [s] from the rows of
a run's ``trajectory.csv`` (:data:`scenarios.episode.CSV_COLUMNS`) and its ``summary.json``:

1. the gap to the lead [m];
2. the speeds of the ego ``v`` and of the lead ``vl`` [m/s] (and ``v_target``, the
   objective's goal, when the objective reads it);
3. the accelerations ``u`` (ego, signal ``a``) and ``w`` (lead, ``al``) [m/s^2], drawn as
   held over each policy step, with the ego's bounds ``[a_min, a_max]`` (and the lead's when
   they differ); the lead's input is drawn dashed with a marker per step, on top;
4. the time headway ``gap / v`` and the time to collision ``gap / (v - vl)`` while closing
   in [s];
5. the robustness: of each atomic predicate of the guarantee alone, ``rho(phi, t)`` of each
   state (``phi`` re-parsed from the summary) and the run's robustness so far (the
   ``robustness_so_far`` column), 0 marked, and the predicate that sets the headline.

The thresholds drawn on panels 1-3 are the run's own spec's: each atomic predicate of the
guarantee ``sum(c_i s_i) op k`` is drawn on the panel of the signal it reads (a line at
``k / c``; a curve when it reads several signals, e.g. ``gap >= 1.5*v`` on the gap panel),
with its violating side hatched; the assumption's predicates are drawn thin and grey. Only a
summary without a readable ``phi`` falls back to the config's ``d_safe``, ``d_max`` and
``v_max`` (:mod:`scripts.plots.predicates`).

The first state with ``rho(phi, t) < 0`` (the first violation) is a vertical line on every
panel, and so is a cut-in (``summary["cut_in_time"]``, the first state of the cut-in car as
the lead). Steps whose control came from anything but a dominant plan (``fallback``,
``shifted`` or ``reactive``, see :mod:`mpc.loop`) are shaded across all panels, one colour per
verdict. matplotlib runs with the Agg backend (no display needed).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scripts.plots import lateral, predicates, pyplot, save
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


# ============================================================================ analysis


@dataclass
class RunView:
    """What the figure shows of a run beyond its columns (:func:`analyse`).

    ``atoms`` are the spec's atomic predicates the run's signals can evaluate; ``rho_pred``
    maps each guarantee predicate's text to ``rho(pred, t)`` for t = 0..N; ``rho_phi`` is
    ``rho(phi, t)`` where decided (None: no readable phi); ``headline`` is ``(t, value,
    texts)``: the state where ``rho(phi, t)`` is least and the predicates whose robustness
    (negated for the assumption's) equals it there (for a temporal phi, somewhere in the
    window ``t .. t + horizon(phi)`` it reads); ``violation`` is ``(t, texts)`` for the
    first state with ``rho(phi, t) < 0`` and the guarantee predicates negative there."""

    trace: dict[str, np.ndarray]
    atoms: list[predicates.Atom]
    rho_pred: dict[str, np.ndarray]
    rho_phi: np.ndarray | None
    headline: tuple[int, float, list[str]] | None
    violation: tuple[int, list[str]] | None
    thw: np.ndarray
    ttc: np.ndarray


def analyse(tr: Mapping, phi_text) -> RunView:
    """The run's per-predicate robustness, headline, first violation, time headway and time
    to collision (the values of :mod:`scripts.plots.predicates` on ``tr``)."""
    import synth

    trace = predicates.run_trace(tr)
    atoms, rho_phi = [], None
    if isinstance(phi_text, str) and len(tr["u"]):
        try:
            atoms = [a for a in predicates.atoms(phi_text)
                     if a.signal is not None and all(n in trace for n in a.pred.signals)]
            phi = synth.parse(phi_text)
            if synth.horizon(phi) < len(trace["gap"]):
                rho_phi = np.asarray(synth.robustness_trace(phi, trace), dtype=float)
        except (synth.SynthError, ValueError, KeyError):
            atoms, rho_phi = [], None
    rho_pred = {a.text: a.robustness(trace) for a in atoms if a.role == "guarantee"}
    rho_all = {a.text: (a.robustness(trace) if a.role == "guarantee" else -a.robustness(trace))
               for a in atoms}
    headline = violation = None
    if rho_phi is not None and len(rho_phi):
        t = int(np.argmin(rho_phi))
        val = float(rho_phi[t])
        tol = 1e-9 * (1 + abs(val))
        tight = [txt for txt, r in rho_all.items() if abs(r[t] - val) <= tol]
        if not tight:  # a temporal phi: the term equal to it somewhere in its window
            window = slice(t, t + synth.horizon(synth.parse(phi_text)) + 1)
            tight = [txt for txt, r in rho_all.items() if np.any(np.abs(r[window] - val) <= tol)]
        headline = (t, val, tight)
        tv = predicates.first_violation(rho_phi)
        if tv is not None:
            violation = (tv, [txt for txt, r in rho_pred.items() if r[tv] < 0])
    return RunView(trace, atoms, rho_pred, rho_phi, headline, violation,
                   predicates.headway(trace["gap"], trace["v"]),
                   predicates.time_to_collision(trace["gap"], trace["v"], trace["vl"]))


# ============================================================================ figures


def plot_trajectory(source, summary: Mapping, out_png: str | Path, *, dpi: int = 100) -> Path:
    """Draw the trajectory figure of a run (:func:`trajectory_figure`) into ``out_png``
    (~1600x1450 px; parent directories are created)."""
    if lateral.has_lateral(source):  # a lane-change run: its top view (scripts.plots.lateral)
        return lateral.plot_lane_change(source, summary, out_png, dpi=dpi)
    return save(trajectory_figure(source, summary, dpi=dpi), out_png, dpi)


def trajectory_figure(source, summary: Mapping, *, dpi: int = 100):
    """The five-panel figure of a run (module docstring) as a matplotlib Figure (the caller
    closes it).

    Parameters
    ----------
    source : path or iterable of row dicts
        The run's ``trajectory.csv`` (see :func:`read_trajectory`).
    summary : mapping
        The run's summary (``summary.json``): ``phi`` gives the predicates drawn; ``config``
        gives ``a_min``, ``a_max``, ``al_min``, ``al_max``, ``v_target`` (and ``d_safe``,
        ``d_max``, ``v_max`` when there is no ``phi``); the title uses ``scenario``, ``seed``,
        ``adversary``, ``controller``, ``collided``, ``robustness``.
    """
    plt = pyplot()
    tr = read_trajectory(source)
    cfg = dict(summary.get("config") or {})
    view = analyse(tr, summary.get("phi"))
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(5, 1, sharex=True, figsize=(16, 14.5), dpi=dpi,
                                 gridspec_kw={"height_ratios": [1.15, 1, 1, 0.8, 1.1]})
        ax_gap, ax_v, ax_a, ax_h, ax_r = axes
        _gap_panel(ax_gap, tr, cfg, summary, view)
        _speed_panel(ax_v, tr, cfg, view)
        _acceleration_panel(ax_a, tr, cfg, view)
        _headway_panel(ax_h, tr, view)
        _robustness_panel(ax_r, tr, view)
        _mark_events(axes, summary, tr, view)
        handles = _mark_verdicts(axes, tr)
        _legends(axes, ax_a, handles)
        fig.suptitle(_title(summary), fontsize=16, fontweight="bold", x=0.01, ha="left")
        sub = _subtitle(summary, tr, summary.get("phi"), view)
        fig.text(0.01, 0.953, sub, fontsize=12, ha="left", va="top", color="#444444",
                 linespacing=1.5)
        fig.tight_layout(rect=(0, 0, 1, 0.965 - 0.0125 * (sub.count("\n") + 1)))
    return fig


_RC = {"font.size": 13, "axes.titlesize": 14, "axes.labelsize": 13, "legend.fontsize": 11,
       "xtick.labelsize": 11, "ytick.labelsize": 11, "axes.spines.top": False,
       "axes.spines.right": False}
_GUARANTEE = "#d62728"
_ASSUME = "#7f7f7f"


def _step(tr) -> float:
    """The policy period [s]."""
    return float(np.median(np.diff(tr["time"])))


def _draw_atoms(ax, tr, view: RunView, signals: tuple[str, ...]) -> list[float]:
    """Draw the thresholds of the spec's predicates read on ``signals`` (the guarantee's red
    and dashed, its violating side hatched; the assumption's thin and grey); returns the
    constant threshold values (for the axis limits)."""
    t, levels = tr["time"], []
    for atom in view.atoms:
        if atom.signal not in signals:
            continue
        thr = atom.threshold(view.trace)
        guar = atom.role == "guarantee"
        label = atom.text if guar else f"assume {atom.text}"
        style = dict(color=_GUARANTEE if guar else _ASSUME, ls="--" if guar else ":",
                     lw=1.6 if guar else 1.2, zorder=2)
        if atom.constant:
            ax.axhline(thr[0], label=label, **style)
            levels.append(float(thr[0]))
        else:
            ax.plot(t, thr, label=label, **style)
            levels += [float(np.min(thr)), float(np.max(thr))]
        if guar:
            far = -1e4 if atom.violated_below else 1e4
            ax.fill_between(t, thr, far, facecolor="none", edgecolor="#7f7f7f", hatch="///"
                            if atom.violated_below else "\\\\\\", alpha=0.35, lw=0, zorder=1)
    return levels


def _gap_panel(ax, tr, cfg: Mapping, summary: Mapping, view: RunView) -> None:
    """The gap with the spec's predicates on it (the config's ``d_safe``/``d_max`` when there
    is no readable phi), the min gap and a collision."""
    t = tr["time"]
    ax.plot(t, tr["gap"], color="#1f77b4", lw=2.2, label="gap")
    levels = _draw_atoms(ax, tr, view, ("gap",))
    if not view.atoms:  # no readable phi: the scenario's settings
        for key in ("d_safe", "d_max"):
            x = cfg.get(key)
            if x:
                ax.axhline(x, color=_GUARANTEE, ls="--", lw=1.6, label=f"{key} = {x:g} m")
                levels.append(float(x))
    i_min = int(np.argmin(tr["gap"]))
    ax.plot(t[i_min], tr["gap"][i_min], "v", color="#1f77b4", ms=10, clip_on=False,
            zorder=5, label=f"min gap {tr['gap'][i_min]:.2f} m")
    if summary.get("collided"):
        ax.plot(t[-1], tr["gap"][-1], "X", color="black", ms=14, clip_on=False,
                zorder=6, label="collision")
    top = max([float(np.max(tr["gap"]))] + [x for x in levels if x < 4 * np.max(tr["gap"])])
    bottom = min([0.0, float(np.min(tr["gap"]))] + levels)
    ax.set_ylim(bottom - 0.05 * (top - bottom + 1), top + 0.08 * (top - bottom + 1))
    ax.set_ylabel("gap [m]")


def _speed_panel(ax, tr, cfg: Mapping, view: RunView) -> None:
    t = tr["time"]
    ax.plot(t, tr["v"], color="#2ca02c", lw=2.2, label="ego v")
    ax.plot(t, tr["vl"], color="#1f77b4", lw=2.2, label="lead vl")
    levels = _draw_atoms(ax, tr, view, ("v", "vl"))
    if not view.atoms and cfg.get("v_max") is not None:
        ax.axhline(cfg["v_max"], color=_GUARANTEE, ls="--", lw=1.6,
                   label=f"v_max = {cfg['v_max']:g} m/s")
        levels.append(float(cfg["v_max"]))
    v_target = cfg.get("v_target")
    if v_target is not None and f"{v_target:g}" in str(cfg.get("objective") or ""):
        ax.axhline(v_target, color="#7f7f7f", ls=":", lw=1.8,
                   label=f"v_target = {v_target:g} m/s (objective)")
        levels.append(float(v_target))
    ax.set_ylabel("speed [m/s]")
    vs = np.concatenate([tr["v"], tr["vl"], levels])
    ax.set_ylim(min(0.0, float(np.min(vs))) - 1.0, float(np.max(vs)) + 2.0)


def _acceleration_panel(ax, tr, cfg: Mapping, view: RunView) -> None:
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
        ax.axhline(a_lo, color="#8c564b", ls=":", lw=1.3, alpha=0.8, zorder=1,
                   label=f"ego bounds [{a_lo:g}, {a_hi:g}]")
        ax.axhline(a_hi, color="#8c564b", ls=":", lw=1.3, alpha=0.8, zorder=1)
    al_lo, al_hi = cfg.get("al_min"), cfg.get("al_max")
    if al_lo is not None and al_hi is not None and (al_lo, al_hi) != (a_lo, a_hi):
        ax.axhline(al_lo, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1,
                   label=f"lead bounds [{al_lo:g}, {al_hi:g}]")
        ax.axhline(al_hi, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1)
    levels = _draw_atoms(ax, tr, view, ("a", "al"))
    ax.axhline(0.0, color="black", lw=0.6, alpha=0.5)
    lims = [x for x in (a_lo, a_hi, al_lo, al_hi) if x is not None] + levels
    lims += [float(np.min(tr["u"], initial=0)), float(np.max(tr["u"], initial=0)),
             float(np.min(tr["w"], initial=0)), float(np.max(tr["w"], initial=0))]
    ax.set_ylim(min(lims) - 0.8, max(lims) + 0.8)
    ax.set_ylabel("acceleration [m/s$^2$]")


#: The time axis of the headway panel is cut at this many seconds (larger values are clipped).
HEADWAY_CAP_S = 10.0


def _headway_panel(ax, tr, view: RunView) -> None:
    """Time headway ``gap / v`` and time to collision ``gap / (v - vl)`` while closing in."""
    t = tr["time"]
    thw, ttc = view.thw, view.ttc
    ax.plot(t, thw, color="#17becf", lw=2.0, label="time headway gap / v")
    if np.any(np.isfinite(ttc)):
        i = int(np.nanargmin(ttc))
        ax.plot(t, ttc, color="#e377c2", lw=2.0, ls="-",
                label="time to collision gap / (v - vl)")
        ax.plot(t[i], min(ttc[i], HEADWAY_CAP_S), "v", color="#e377c2", ms=9, clip_on=False,
                zorder=5, label=f"min TTC {ttc[i]:.2f} s (t = {t[i]:.1f} s)")
    else:
        ax.plot([], [], color="#e377c2", lw=2.0, label="time to collision: never closing in")
    finite = np.concatenate([thw[np.isfinite(thw)], ttc[np.isfinite(ttc)]])
    top = min(HEADWAY_CAP_S, float(np.max(finite))) if len(finite) else HEADWAY_CAP_S
    ax.set_ylim(0.0, 1.1 * max(top, 1.0))
    ax.set_ylabel("time [s]")


def _robustness_panel(ax, tr, view: RunView) -> None:
    """Each guarantee predicate's robustness, ``rho(phi, t)`` and the robustness so far."""
    t, n = tr["time"], len(tr["u"])
    colors = ["#1f77b4", "#2ca02c", "#ff7f0e", "#17becf", "#bcbd22", "#e377c2", "#7f7f7f"]
    values = []
    for i, (text, r) in enumerate(view.rho_pred.items()):
        j = int(np.argmin(r))
        ax.plot(t[:len(r)], r, color=colors[i % len(colors)], lw=1.3, alpha=0.85,
                label=f"{text}   (min {r[j]:.3g} at {t[j]:.1f} s)")
        values.append(r)
    rho_t = view.rho_phi
    if rho_t is not None:  # a temporal phi is decided only where its window fits in the run
        ax.plot(t[:len(rho_t)], rho_t, color="#8c564b", lw=1.8, alpha=0.9,
                label="rho(phi, t)")
        values.append(rho_t)
    so_far = tr.get("robustness_so_far")
    if so_far is not None and np.any(np.isfinite(so_far)):
        ax.plot(t[1:n + 1], so_far, color="black", lw=2.4, label="robustness so far")
        values.append(so_far[np.isfinite(so_far)])
    if view.headline is not None:
        k, val, texts = view.headline
        who = " = " + " & ".join(texts) if texts else ""
        ax.plot(t[k], val, "o", ms=10, mfc="none", mec="black", mew=2, zorder=6,
                label=f"headline {val:.3g}{who} (t = {t[k]:.1f} s)")
    if view.violation is not None and rho_t is not None:
        k = view.violation[0]
        ax.plot(t[k], rho_t[k], "X", color=_GUARANTEE, ms=12, zorder=7, clip_on=False,
                label=f"first violation (t = {t[k]:.1f} s)")
    ax.axhline(0.0, color=_GUARANTEE, ls="--", lw=1.4, label="0 (violated below)")
    if values:  # the terms that decide (small values) readable; a far speed limit is cut
        allv = np.concatenate([np.asarray(v, dtype=float) for v in values])
        allv = allv[np.isfinite(allv)]
        decide = np.concatenate([np.asarray(v, dtype=float) for v in values[-2:]])
        decide = decide[np.isfinite(decide)]
        if len(allv):
            lo = min(0.0, float(np.min(allv)))
            hi = float(np.max(decide)) if len(decide) else float(np.max(allv))
            hi = max(hi, 1.0)
            ax.set_ylim(lo - 0.08 * (hi - lo), hi + 0.15 * (hi - lo))
    ax.set_ylabel("robustness")
    ax.set_xlabel("time [s]")
    ax.set_xlim(t[0], t[-1])


def _mark_events(axes, summary: Mapping, tr, view: RunView) -> None:
    """A cut-in and the first violation as vertical lines on every panel."""
    t_cut = summary.get("cut_in_time")
    if isinstance(t_cut, (int, float)) and not isinstance(t_cut, bool):
        for ax in axes:
            ax.axvline(t_cut, color="#9467bd", lw=2.0, ls="-.", zorder=2,
                       label=f"cut-in (t = {t_cut:.1f} s)" if ax is axes[0] else None)
    if view.violation is not None:
        k, texts = view.violation
        what = ": " + ", ".join(texts) if texts else ""
        for ax in axes:
            ax.axvline(tr["time"][k], color="black", lw=2.0, ls=(0, (1, 1.5)), zorder=6,
                       label=f"first violation t = {tr['time'][k]:.1f} s{what}"
                       if ax is axes[0] else None)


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


def _subtitle(summary: Mapping, tr, phi, view: RunView) -> str:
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
    if view.headline is not None:
        k, val, texts = view.headline
        line = f"robustness {val:.3g} at t = {tr['time'][k]:.1f} s"
        if texts:
            line += " is the term " + " & ".join(texts)
        others = [f"{txt}: {float(np.min(r)):.3g}" for txt, r in view.rho_pred.items()
                  if txt not in texts]
        if others:
            line += ";  the other guarantee terms' minima: " + ", ".join(others)
        text += "\n" + line
    if summary.get("feasible_start") is False:
        text += ("\nno safe controller was proven from the start state (summary.json's notes "
                 "say why each tier ended); the steps not certified are shaded")
    return text
