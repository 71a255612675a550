"""Figures of a closed-loop run: the trajectory plot and the episode GIF.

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
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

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
    """Draw the three-panel trajectory figure of a run into ``out_png`` (~1600x1000 px).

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
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    tr = read_trajectory(source)
    cfg = dict(summary.get("config") or {})
    t, T = tr["time"], float(np.median(np.diff(tr["time"])))
    n = len(tr["u"])
    t_steps = t[: n + 1]

    rc = {"font.size": 13, "axes.titlesize": 14, "axes.labelsize": 13, "legend.fontsize": 11,
          "xtick.labelsize": 11, "ytick.labelsize": 11, "axes.spines.top": False,
          "axes.spines.right": False}
    with plt.rc_context(rc):
        fig, axes = plt.subplots(4, 1, sharex=True, figsize=(16, 12.5), dpi=dpi,
                                 gridspec_kw={"height_ratios": [1.15, 1, 1, 0.9]})
        ax_gap, ax_v, ax_a, ax_r = axes

        # --- gap
        ax_gap.plot(t, tr["gap"], color="#1f77b4", lw=2.2, label="gap")
        d_safe = cfg.get("d_safe")
        if d_safe is not None:
            ax_gap.axhline(d_safe, color="#d62728", ls="--", lw=1.6,
                           label=f"d_safe = {d_safe:g} m")
            lo = min(0.0, float(np.min(tr["gap"])))
            ax_gap.axhspan(lo - 100.0, d_safe, facecolor="none", edgecolor="#7f7f7f",
                           hatch="///", alpha=0.35, lw=0, label="gap < d_safe")
        d_max = cfg.get("d_max") or 0.0
        if d_max > 0:  # platoon: the band's top
            ax_gap.axhline(d_max, color="#d62728", ls="--", lw=1.6, label=f"d_max = {d_max:g} m")
            ax_gap.axhspan(d_max, d_max + 100.0, facecolor="none", edgecolor="#7f7f7f",
                           hatch="\\\\\\", alpha=0.35, lw=0, label="gap > d_max")
        i_min = int(np.argmin(tr["gap"]))
        ax_gap.plot(t[i_min], tr["gap"][i_min], "v", color="#1f77b4", ms=10, clip_on=False,
                    zorder=5, label=f"min gap {tr['gap'][i_min]:.2f} m")
        if summary.get("collided"):
            ax_gap.plot(t[-1], tr["gap"][-1], "X", color="black", ms=14, clip_on=False,
                        zorder=6, label="collision")
        top = max(float(np.max(tr["gap"])), d_max)
        bottom = min(0.0, float(np.min(tr["gap"])))
        ax_gap.set_ylim(bottom - 0.05 * (top - bottom + 1), top + 0.08 * (top - bottom + 1))
        ax_gap.set_ylabel("gap [m]")

        # --- speeds
        ax_v.plot(t, tr["v"], color="#2ca02c", lw=2.2, label="ego v")
        ax_v.plot(t, tr["vl"], color="#1f77b4", lw=2.2, label="lead vl")
        if cfg.get("v_max") is not None:
            ax_v.axhline(cfg["v_max"], color="#d62728", ls="--", lw=1.6,
                         label=f"v_max = {cfg['v_max']:g} m/s")
        if cfg.get("v_target") is not None and not d_max:  # platoon: no speed goal
            ax_v.axhline(cfg["v_target"], color="#7f7f7f", ls=":", lw=1.8,
                         label=f"v_target = {cfg['v_target']:g} m/s")
        ax_v.set_ylabel("speed [m/s]")
        vs = np.concatenate([tr["v"], tr["vl"], [cfg.get("v_max", 0.0)]])
        ax_v.set_ylim(min(0.0, float(np.min(vs))) - 1.0, float(np.max(vs)) + 2.0)

        # --- accelerations, held over each step
        if n:
            ax_a.step(t_steps, np.append(tr["u"], tr["u"][-1]), where="post",
                      color="#2ca02c", lw=2.2, label="ego u", zorder=3)
            # the lead on top, dashed, with a marker per step: visible on a bound or on u
            ax_a.step(t_steps, np.append(tr["w"], tr["w"][-1]), where="post",
                      color="#1f77b4", lw=2.0, ls=(0, (5, 3)), label="lead w", zorder=4)
            ax_a.plot(t[:n] + T / 2, tr["w"], "o", color="#1f77b4", ms=3.5, zorder=5)
        a_lo, a_hi = cfg.get("a_min"), cfg.get("a_max")
        if a_lo is not None and a_hi is not None:
            ax_a.axhline(a_lo, color="#d62728", ls=":", lw=1.3, alpha=0.8, zorder=1,
                         label=f"ego bounds [{a_lo:g}, {a_hi:g}]")
            ax_a.axhline(a_hi, color="#d62728", ls=":", lw=1.3, alpha=0.8, zorder=1)
        al_lo, al_hi = cfg.get("al_min"), cfg.get("al_max")
        if al_lo is not None and al_hi is not None and (al_lo, al_hi) != (a_lo, a_hi):
            ax_a.axhline(al_lo, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1,
                         label=f"lead bounds [{al_lo:g}, {al_hi:g}]")
            ax_a.axhline(al_hi, color="#9467bd", ls=":", lw=1.3, alpha=0.8, zorder=1)
        ax_a.axhline(0.0, color="black", lw=0.6, alpha=0.5)
        lims = [x for x in (a_lo, a_hi, cfg.get("al_min"), cfg.get("al_max")) if x is not None]
        lims += [float(np.min(tr["u"], initial=0)), float(np.max(tr["u"], initial=0)),
                 float(np.min(tr["w"], initial=0)), float(np.max(tr["w"], initial=0))]
        ax_a.set_ylim(min(lims) - 0.8, max(lims) + 0.8)
        ax_a.set_ylabel("acceleration [m/s$^2$]")

        # --- robustness over time
        rho_t = _step_robustness(summary.get("phi"), tr)
        if rho_t is not None:
            ax_r.plot(t, rho_t, color="#8c564b", lw=1.6, alpha=0.9, label="rho(phi, t)")
        so_far = tr.get("robustness_so_far")
        if so_far is not None and np.any(np.isfinite(so_far)):
            ax_r.plot(t[1:n + 1], so_far, color="black", lw=2.2, label="robustness so far")
        ax_r.axhline(0.0, color="#d62728", ls="--", lw=1.4, label="0 (phi violated below)")
        ax_r.set_ylabel("robustness")
        ax_r.set_xlabel("time [s]")
        ax_r.set_xlim(t[0], t[-1])

        # --- the cut-in
        t_cut = summary.get("cut_in_time")
        if isinstance(t_cut, (int, float)) and not isinstance(t_cut, bool):
            for ax in axes:
                ax.axvline(t_cut, color="#9467bd", lw=2.0, ls="-.", zorder=2,
                           label=f"cut-in (t = {t_cut:.1f} s)" if ax is ax_gap else None)

        # --- verdict spans on every panel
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

        for ax in axes:
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                      borderaxespad=0.0)
        if handles:
            ax_a.legend(handles=ax_a.get_legend_handles_labels()[0] + handles,
                        loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                        borderaxespad=0.0)

        fig.suptitle(_title(summary), fontsize=16, fontweight="bold", x=0.01, ha="left")
        phi = summary.get("phi")
        sub = _subtitle(summary, tr, phi)
        fig.text(0.01, 0.94, sub, fontsize=12, ha="left", va="top", color="#444444",
                 linespacing=1.5)
        fig.tight_layout(rect=(0, 0, 1, 0.915 if "\n" in sub else 0.93))
        out = Path(out_png)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
        plt.close(fig)
    return out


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


def have_mp4() -> bool:
    """True when imageio-ffmpeg (the optional extra ``rhsim[video]``) is installed."""
    import importlib.util

    return importlib.util.find_spec("imageio_ffmpeg") is not None


def overlay(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """``frame`` (H, W, 3) uint8 with ``lines`` of text in a dark box at its top left."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    draw = ImageDraw.Draw(img, "RGBA")
    size = max(12, img.height // 14)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    pad, y = size // 2, size // 2
    boxes = [draw.textbbox((0, 0), t, font=font) for t in lines]
    w = max((b[2] - b[0] for b in boxes), default=0) + 2 * pad
    h = sum(b[3] - b[1] + size // 3 for b in boxes) + 2 * pad
    draw.rectangle([pad, pad, pad + w, pad + h], fill=(0, 0, 0, 150))
    for t, b in zip(lines, boxes, strict=True):
        draw.text((2 * pad, y + pad), t, font=font, fill=(255, 255, 255, 255))
        y += b[3] - b[1] + size // 3
    return np.asarray(img)


def frame_captions(result) -> list[list[str]]:
    """Per frame of an :class:`scenarios.episode.EpisodeResult` (one per state): the time,
    the gap and the step's verdict."""
    out = []
    n = len(result.u)
    for k in range(len(result.frames)):
        kk = min(k, len(result.states) - 1)
        verdict = result.verdicts[k] if k < n else "end"
        g = float(result.states[kk][0])
        out.append([f"t = {result.times[kk]:5.1f} s   step {k}",
                    f"gap {g:6.2f} m   v {result.states[kk][1]:5.1f} m/s",
                    f"verdict {verdict}"])
    return out


def write_animation(frames: Sequence[np.ndarray], path_stem: str | Path, fps: float = 5.0,
                    captions: Sequence[Sequence[str]] | None = None) -> Path:
    """The frames as ``PATH_STEM.mp4`` when imageio-ffmpeg is installed, else as
    ``PATH_STEM.gif``, each frame with its caption lines drawn over it. Returns the path."""
    if captions is not None:
        frames = [overlay(f, c) for f, c in zip(frames, captions, strict=True)]
    stem = Path(path_stem)
    if have_mp4():
        import imageio.v2 as imageio

        if not len(frames):
            raise ProblemError("no frames to write (run with rendering on)")
        path = stem.with_suffix(".mp4")
        path.parent.mkdir(parents=True, exist_ok=True)
        with imageio.get_writer(path, fps=float(fps), codec="libx264", quality=7,
                                macro_block_size=16, ffmpeg_log_level="error") as w:
            for f in frames:
                w.append_data(np.asarray(f, dtype=np.uint8))
        return path
    return write_gif(frames, stem.with_suffix(".gif"), fps=fps)


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 5.0) -> Path:
    """Write rgb frames (each (height, width, 3) uint8) as a looping GIF at ``fps``."""
    import imageio.v2 as imageio

    if not len(frames):
        raise ProblemError("no frames to write (run with rendering on)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames],
                    duration=1000.0 / float(fps), loop=0)
    return path
