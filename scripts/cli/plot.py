"""``rhsim plot DIR``: redraw ``DIR/trajectory.png`` from ``DIR/trajectory.csv`` and
``DIR/summary.json``, without re-running anything (:mod:`scripts.plots.trajectory`).

``rhsim plot DIR DIR ...`` (several run folders) or ``rhsim plot SWEEP`` (a sweep folder with
kept episodes, ``rhsim sweep --keep-trajectories``) overlays the runs in one figure
(:mod:`scripts.plots.overlay`), written to ``--out`` or ``overlay.png`` in the sweep folder /
the folder holding the runs.

Missing or malformed run files, and a folder that is neither a run nor a sweep with kept
episodes, are a :class:`synth.errors.ProblemError`: exit status 2 with a one-line message.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from scripts import checks
from synth.errors import ProblemError

#: summary.json entries the figure reads, with the types it needs (None is allowed)
_SUMMARY_NUMBERS = ("robustness", "min_gap")
_CONFIG_NUMBERS = ("d_safe", "v_max", "v_target", "a_min", "a_max", "al_min", "al_max",
                   "horizon", "eps")
#: The most runs one overlay draws.
MAX_OVERLAY = 200


def register(sub) -> None:
    """Add the ``plot`` subcommand to the ``rhsim`` subparsers ``sub``."""
    q = sub.add_parser(
        "plot", help="redraw a run's figures from its files, or overlay several runs",
        description="Redraw DIR/trajectory.png from DIR/trajectory.csv and DIR/summary.json. "
        "With several run directories, or a sweep directory whose episodes were kept "
        "(rhsim sweep --keep-trajectories), overlay the runs in one figure (one colour per "
        "run, labelled by controller, horizon and adversary).")
    q.add_argument("dirs", nargs="+", metavar="DIR",
                   help="a run directory written by `rhsim run` (several: overlay them), or a "
                   "sweep directory with kept episodes")
    q.add_argument("--out", default=None, metavar="PNG",
                   help="write the figure here instead of DIR/trajectory.png (one run) or "
                   "overlay.png next to the runs (an overlay)")
    q.add_argument("--dpi", type=_dpi, default=100, metavar="N",
                   help="pixels per inch of the figure (default 100: ~1600x1450 px for one "
                   "run, ~1500x1100 px for an overlay)")
    q.set_defaults(func=cmd_plot)


def _dpi(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of pixels per inch, "
                                         f"got {text!r}") from None
    if not 20 <= n <= 600:
        raise argparse.ArgumentTypeError(f"expected 20..600 pixels per inch, got {n}")
    return n


def cmd_plot(args) -> int:
    dirs = [Path(d) for d in args.dirs]
    if len(dirs) == 1 and not _is_sweep(dirs[0]):
        from scripts.plots.trajectory import plot_trajectory

        d = dirs[0]
        summary = read_summary(d)
        png = checks.output_file(args.out, "--out", "trajectory.png") if args.out is not None \
            else d / "trajectory.png"
        png = plot_trajectory(d / "trajectory.csv", summary, png, dpi=args.dpi)
        print(f"wrote {png}")
        return 0
    return _overlay(dirs, args.out, args.dpi)


def _overlay(dirs: list[Path], out: str | None, dpi: int = 100) -> int:
    from scripts.plots.overlay import plot_overlay

    runs = run_dirs(dirs)
    if out is not None:
        png = checks.output_file(out, "--out", "overlay.png")
    elif len(dirs) == 1:  # a sweep folder
        png = dirs[0] / "overlay.png"
    else:
        png = Path(os.path.commonpath([str(d.resolve().parent) for d in runs])) / "overlay.png"
    pairs = [(read_summary(d), d / "trajectory.csv") for d in runs]
    names = [_name(d) for d in runs]
    png = plot_overlay(pairs, png, names=names, dpi=dpi)
    print(f"wrote {png}  ({len(runs)} runs)")
    return 0


def _name(d: Path) -> str:
    return d.resolve().name


def _is_sweep(d: Path) -> bool:
    """A sweep's output folder (results.csv or episodes/), not a run folder."""
    return d.is_dir() and not (d / "summary.json").exists() and (
        (d / "results.csv").is_file() or (d / "episodes").is_dir())


def run_dirs(dirs: list[Path]) -> list[Path]:
    """The run folders of ``dirs``: each a run folder (with summary.json), or a sweep folder
    whose kept episodes (``episodes/*/summary.json``) are taken in name order."""
    out: list[Path] = []
    for d in dirs:
        if not d.is_dir():
            raise ProblemError(f"{d} is not a directory (expected a run directory written by "
                               "`rhsim run`, or a sweep directory)")
        if (d / "summary.json").is_file():
            out.append(d)
        elif _is_sweep(d):
            eps = d / "episodes"
            kept = sorted(p for p in eps.glob("*/") if (p / "summary.json").is_file()) \
                if eps.is_dir() else []
            if not kept:
                raise ProblemError(f"{d} is a sweep directory without kept episodes (no "
                                   f"{d / 'episodes'}/*/summary.json): re-run the sweep with "
                                   "--keep-trajectories to overlay its runs")
            out += kept
        else:
            raise ProblemError(f"{d} is not a run directory: no summary.json (expected a "
                               "directory written by `rhsim run`, or a sweep directory with "
                               "kept episodes, `rhsim sweep --keep-trajectories`)")
    if len(out) > MAX_OVERLAY:
        raise ProblemError(f"{len(out)} runs to overlay, over the limit of {MAX_OVERLAY} per "
                           "figure: name fewer run directories")
    resolved = [p.resolve() for p in out]
    twice = sorted({str(p) for p, r in zip(out, resolved, strict=True) if resolved.count(r) > 1})
    if twice:
        raise ProblemError(f"the same run directory is named twice: {', '.join(twice)}")
    return out


def read_summary(d: Path) -> dict:
    """``d/summary.json`` as a dict, with the entries the figure reads type-checked."""
    if not d.is_dir():
        raise ProblemError(f"{d} is not a directory (expected a run directory written by "
                           "`rhsim run`)")
    summary_path = d / "summary.json"
    if not summary_path.is_file():
        raise ProblemError(f"{summary_path} not found (a run directory has summary.json and "
                           "trajectory.csv)")
    from synth.validate import read_text_file

    try:
        summary = json.loads(read_text_file(summary_path, "summary (JSON)"))
    except json.JSONDecodeError as exc:
        raise ProblemError(f"{summary_path} is not valid JSON: {exc}") from None
    if not isinstance(summary, dict):
        raise ProblemError(f"{summary_path}: expected a JSON object")
    _check_summary(summary, summary_path)
    return summary


def _check_summary(summary: dict, path: Path) -> None:
    """The entries of a summary.json that the figure reads must have the right types."""
    cfg = summary.get("config")
    if cfg is not None and not isinstance(cfg, dict):
        raise ProblemError(f"{path}: \"config\" must be a JSON object, got "
                           f"{type(cfg).__name__}", key="config")
    for where, table, keys in (("", summary, _SUMMARY_NUMBERS),
                               ("config.", cfg or {}, _CONFIG_NUMBERS)):
        for k in keys:
            v = table.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ProblemError(f"{path}: \"{where}{k}\" must be a number or null, got "
                                   f"{v!r}", key=f"{where}{k}")
    for k in ("collided", "feasible_start"):
        v = summary.get(k)
        if v is not None and not isinstance(v, bool):
            raise ProblemError(f"{path}: \"{k}\" must be true or false, got {v!r}", key=k)
