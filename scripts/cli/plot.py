"""``rhsim plot DIR``: redraw ``DIR/trajectory.png`` from ``DIR/trajectory.csv`` and
``DIR/summary.json``, without re-running anything (:mod:`scripts.plots.trajectory`).

Missing or malformed run files are a :class:`synth.errors.ProblemError`: exit status 2 with a
one-line message.
"""

from __future__ import annotations

import json
from pathlib import Path

from scripts import checks
from synth.errors import ProblemError

#: summary.json entries the figure reads, with the types it needs (None is allowed)
_SUMMARY_NUMBERS = ("robustness", "min_gap")
_CONFIG_NUMBERS = ("d_safe", "v_max", "v_target", "a_min", "a_max", "al_min", "al_max",
                   "horizon", "eps")


def register(sub) -> None:
    """Add the ``plot`` subcommand to the ``rhsim`` subparsers ``sub``."""
    q = sub.add_parser(
        "plot", help="redraw a run's figures from its files",
        description="Redraw DIR/trajectory.png from DIR/trajectory.csv and DIR/summary.json.")
    q.add_argument("dir", metavar="DIR", help="a run directory written by `rhsim run`")
    q.add_argument("--out", default=None, metavar="PNG",
                   help="write the figure here instead of DIR/trajectory.png")
    q.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    from scripts.plots.trajectory import plot_trajectory

    d = Path(args.dir)
    summary = read_summary(d)
    png = checks.output_file(args.out, "--out", "trajectory.png") if args.out is not None \
        else d / "trajectory.png"
    png = plot_trajectory(d / "trajectory.csv", summary, png)
    print(f"wrote {png}")
    return 0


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
