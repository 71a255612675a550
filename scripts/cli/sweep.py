"""``rhsim sweep SCENARIO``: the command line of the sweep (:mod:`scripts.sweep`): its flags,
the canonical command written into report.md, and the summary line."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from scripts.checks import UsageError
from scripts.sweep.backends import BACKENDS

#: The settings ``rhsim run`` and ``rhsim sweep`` take as flags of their own.
SHORTHANDS = {"steps": ("N", "policy steps of each episode"),
              "horizon": ("H", "horizon H [steps]"), "eps": ("E", "robustness margin")}


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="run many episodes (seeds x adversaries x grid) on a pool or Ray",
        description="Run every combination of seed, adversary and grid point as an episode "
        "(a pure function of scenario config and seed); write results.csv, report.md and "
        "plots into --out. Re-running the same command skips finished episodes and retries "
        "failed ones.")
    p.add_argument("scenario", help="a bundled scenario (follow, stop-and-go, cut-in, platoon, "
                   "lane-change; see rhsim list) or a scenario file FILE.toml")
    p.add_argument("--seeds", default="0:100",
                   help="A:B (half-open), A:B:step or a comma list (default 0:100)")
    p.add_argument("--adversary", action="append", default=None, metavar="NAME|all",
                   help="adversary (repeat or comma-separate; 'all' for every one; "
                   "default: the scenario's)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a scenario setting to vary (repeatable; the product is swept)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed scenario setting (repeatable)")
    for key, (metavar, what) in SHORTHANDS.items():  # as `rhsim run` takes them
        p.add_argument(f"--{key}", default=None, metavar=metavar,
                       help=f"{what} (shorthand for --set {key}={metavar})")
    p.add_argument("--controller", default="rhc", metavar="NAME[,NAME...]",
                   help="ego controller(s), comma-separated to compare them in one sweep: rhc "
                   "(default), idm, or your own module:attr or path/to/file.py:attr")
    p.add_argument("--keep-trajectories", action="store_true",
                   help="keep each episode's run directory (summary.json, trajectory.csv) in "
                   "OUT/episodes/, so `rhsim plot` redraws any of them")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="parallel episodes (default: the number of CPUs; 1 runs in-process)")
    p.add_argument("--backend", default="process", choices=BACKENDS,
                   help="process: a local process pool; ray: Ray (pip install 'rhsim[ray]')")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default runs/sweep-SCENARIO); re-running into the "
                   "same directory resumes the sweep")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--user-timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit of each call into a user controller or adversary "
                   "(default 5 s; an overrun fails that episode)")
    p.set_defaults(func=cmd_sweep)


def settings(args) -> list[str]:
    """``--set KEY=VALUE`` items with the shorthands (``--steps N``, ...) folded in as
    ``--set`` items; a shorthand and a ``--set`` of the same key must agree."""
    from scripts.sweep.plan import parse_assignments

    items = list(args.settings)
    given = parse_assignments(items, "--set")
    for key in SHORTHANDS:
        value = getattr(args, key, None)
        if value is None:
            continue
        if any(g.partition("=")[0].strip() == key for g in args.grid):
            raise UsageError(f"--{key} {value} and --grid {key}=... both set {key}; give one "
                             "of them")
        if key in given and given[key] != str(value).strip():
            raise UsageError(f"--{key} {value} and --set {key}={given[key]} disagree; give "
                             "one of them")
        if key not in given:
            items.append(f"{key}={str(value).strip()}")
    return items


def canonical_command(args) -> str:
    parts = ["rhsim", "sweep", args.scenario, "--seeds", args.seeds]
    for a in args.adversary or []:
        parts += ["--adversary", a]
    for g in args.grid:
        parts += ["--grid", g]
    for s in settings(args):
        parts += ["--set", s]
    parts += ["--controller", args.controller, "--workers", str(args.workers),
              "--backend", args.backend]
    if args.keep_trajectories:
        parts += ["--keep-trajectories"]
    if args.user_timeout is not None:
        parts += ["--user-timeout", f"{args.user_timeout:g}"]
    if args.address:
        parts += ["--address", args.address]
    parts += ["--out", str(args.out or default_out(args.scenario))]
    return shlex.join(parts)


def default_out(scenario: str) -> str:
    """runs/sweep-NAME, NAME the bundled name or the scenario file's stem."""
    return f"runs/sweep-{Path(scenario).stem if scenario.endswith('.toml') else scenario}"


def cmd_sweep(args) -> int:
    from scripts import checks
    from scripts.sweep.plan import make_plan, parse_assignments, parse_seeds
    from scripts.sweep.runner import run_sweep

    advs, grid = _adversaries(args.adversary), _grid(args.grid)
    out_text = args.out if args.out is not None else default_out(args.scenario)
    keep = Path(out_text) / "episodes" if args.keep_trajectories else None
    plan = make_plan(args.scenario, seeds=parse_seeds(args.seeds), adversaries=advs, grid=grid,
                     settings=parse_assignments(settings(args), "--set"),
                     controller=args.controller, keep=keep, user_timeout=args.user_timeout)
    out = checks.output_dir(out_text)
    res = run_sweep(plan, out, workers=args.workers, backend=args.backend,
                    address=args.address, progress=not args.quiet,
                    command=canonical_command(args))
    print(f"{res.total} episodes: {res.ran} run, {res.skipped} already done, "
          f"{res.failed} failed -> {res.out}/ ({', '.join(p.name for p in res.files)})")
    if res.failed:
        print(f"rhsim sweep: {res.failed} of {res.ran} episodes failed (status=failed rows in "
              f"{res.out / 'results.csv'}; re-running retries them)", file=sys.stderr)
        return 1
    return 0


def _adversaries(items: list[str] | None) -> list[str] | None:
    """``--adversary`` (repeated, comma-separated) as one list; None: the scenario's."""
    if not items:
        return None
    advs = [a.strip() for item in items for a in item.split(",") if a.strip()]
    if "all" in advs and len(advs) > 1:
        raise UsageError("--adversary all cannot be combined with names")
    return advs


def _grid(items: list[str]) -> dict[str, list[str]]:
    """``--grid KEY=V1,V2,...`` (repeated) as a dict, each key once."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--grid {item!r}: expected KEY=V1,V2,...")
        if key.strip() in grid:
            raise UsageError(f"--grid {key.strip()} given twice")
        grid[key.strip()] = [v.strip() for v in values.split(",")]
    return grid
