"""``rhsim run``: one closed-loop episode.

``rhsim run SCENARIO`` (a bundled name or a scenario file) runs
:func:`scenarios.episode.run_episode` with a progress bar on stderr and writes ``summary.json``,
``trajectory.csv`` and ``trajectory.png`` (``episode.mp4`` or ``episode.gif`` with ``--gif``)
into ``--out`` (default: a fresh ``runs/SCENARIO-SEED``, then ``runs/SCENARIO-SEED-1``, ...;
an existing non-empty ``--out`` is refused unless ``--force``). ``--json`` prints the summary as
one JSON object on stdout (plus ``"out"``, the directory); anything a library prints while the
episode runs is sent to stderr, so stdout stays parseable.

Bad input (an unknown scenario, adversary, controller or setting, a malformed ``KEY=VALUE``,
missing or malformed run files) is a :class:`synth.errors.ProblemError`: exit status 2 with a
one-line message that lists what is known.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from pathlib import Path

from scripts import checks
from synth.errors import ProblemError

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def register(sub) -> None:
    """Add the ``run`` subcommand to the ``rhsim`` subparsers ``sub``."""
    p = sub.add_parser(
        "run", help="run one closed-loop driving episode",
        description="Run one closed-loop episode of a driving scenario (the receding-horizon "
        "controller or the IDM baseline against an adversarial lead) and write "
        "summary.json, trajectory.csv and trajectory.png.")
    p.add_argument("scenario", help="a bundled scenario (follow, stop-and-go, cut-in, platoon; see "
                   "rhsim list) or a scenario file FILE.toml")
    p.add_argument("--seed", type=int, default=0,
                   help="episode seed (default 0): the adversary's draws and the cut-in time")
    p.add_argument("--adversary", default=None, metavar="NAME|MODULE:ATTR|FILE.py:ATTR",
                   help="lead's driver (default: the scenario's): worst-case, hard-brake, "
                   "stop-and-go, random, or your own class/factory with reset(seed) and "
                   "__call__(k, obs, plan) (scenarios.adversaries.Adversary)")
    p.add_argument("--controller", default="rhc", metavar="{rhc,idm,MODULE:ATTR,FILE.py:ATTR}",
                   help="ego controller: rhc (receding-horizon synthesis, default), idm "
                   "(highway-env's IDM baseline) or your own class/factory with "
                   "act(observation) -> acceleration (scenarios.controllers.Controller)")
    p.add_argument("--steps", default=None, help="policy steps (shorthand for --set steps=N)")
    p.add_argument("--horizon", default=None,
                   help="horizon H [steps] (shorthand for --set horizon=H)")
    p.add_argument("--eps", default=None, help="robustness margin (shorthand for --set eps=E)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field (repeatable), e.g. --set gap0=20")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: a fresh runs/SCENARIO-SEED, then "
                   "runs/SCENARIO-SEED-1, ...); an existing non-empty DIR is refused unless "
                   "--force")
    p.add_argument("--force", action="store_true",
                   help="write into an existing non-empty --out (its run files are replaced)")
    p.add_argument("--gif", "--video", dest="gif", action="store_true",
                   help="also render the road as an animation: episode.mp4 when imageio-ffmpeg "
                   "is installed (pip install 'rhsim[video]'), else episode.gif (needs "
                   "SDL_VIDEODRIVER unset or offscreen)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON object on stdout")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar, and only the run directory on stdout")
    p.set_defaults(func=cmd_run)


# ============================================================================ run


#: The settings whose empty text means something: no objective, the family's guarantee or
#: assumption (``--set objective=`` turns a bundled scenario's objective off).
EMPTY_MEANS = {"objective": "no objective", "minimize": "no objective",
               "guarantee": "the family's guarantee", "assume": "the family's assumption"}


def parse_settings(items: list[str]) -> dict[str, str]:
    """``["KEY=VALUE", ...]`` as a dict (later items win); malformed items are errors."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if sep and key and not value.strip() and key.rpartition(".")[2] not in EMPTY_MEANS:
            raise ProblemError(f"--set {item!r}: the value of {key!r} is empty; expected "
                               f"KEY=VALUE with a value, e.g. gap0=20 (an empty value is "
                               f"allowed for {', '.join(EMPTY_MEANS)} only)")
        if not sep or not key:
            raise ProblemError(f"malformed --set {item!r}: expected KEY=VALUE, e.g. gap0=20")
        out[key] = value.strip()
    return out


def build_scenario(args):
    """The scenario named by ``args.scenario`` with the shorthands and ``--set`` applied."""
    from scenarios.library import resolve_scenario

    scenario = resolve_scenario(args.scenario)
    settings = parse_settings(args.settings)
    for key in ("steps", "horizon", "eps"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = str(value)
    return scenario.with_settings(settings) if settings else scenario


def cmd_run(args) -> int:
    scenario, adversary = _resolve(args)
    out = _out_dir(args, scenario)
    result = _run_with_progress(scenario, args.seed, args.controller, adversary, args.gif,
                                quiet=args.quiet)
    summary, files = _write_run(result, out, scenario, args.gif)
    if args.json:
        print(json.dumps(_finite({**summary, "out": str(out)}), allow_nan=False, default=str))
    elif args.quiet:
        print(out)
    else:
        print(format_summary(summary, out, files))
    return 0


def _resolve(args):
    """The scenario and the adversary's name, every name and user reference checked."""
    from scenarios.controllers import is_user_ref
    from scenarios.episode import CONTROLLERS, adversary_names

    scenario = build_scenario(args)
    if args.controller not in CONTROLLERS and not is_user_ref(args.controller):
        raise ProblemError(f"unknown controller {args.controller!r}; known controllers: "
                           f"{', '.join(CONTROLLERS)}, or your own: module:attr or "
                           "path/to/file.py:attr")
    adversary = args.adversary or scenario.adversary
    if adversary not in adversary_names() and not is_user_ref(adversary):
        raise ProblemError(f"unknown adversary {adversary!r}; known adversaries: "
                           f"{', '.join(adversary_names())}, or your own: module:attr or "
                           "path/to/file.py:attr")
    checks.check_user_code(scenario, args.controller, adversary)
    if args.gif and os.environ.get("SDL_VIDEODRIVER") == "dummy":
        raise ProblemError("--gif: SDL_VIDEODRIVER=dummy makes highway-env render black "
                           "frames; unset it or set SDL_VIDEODRIVER=offscreen")
    checks.seed(args.seed)
    return scenario, adversary


def _out_dir(args, scenario) -> Path:
    if args.out is not None:
        return checks.fresh_output_dir(args.out, "--out", force=args.force, clear=RUN_FILES)
    # a fresh folder per run: never a silent overwrite
    return checks.output_dir(checks.next_free_dir(Path("runs") / f"{scenario.name}-{args.seed}"),
                             "--out")


def _write_run(result, out: Path, scenario, gif: bool) -> tuple[dict, list[str]]:
    """The run's files (summary, trajectory, certificates, figure, animation): the summary
    and the names written."""
    from scripts.plots.animation import frame_captions, write_animation
    from scripts.plots.trajectory import plot_trajectory

    result.write(out)
    summary = result.summary()
    plot_trajectory(out / "trajectory.csv", summary, out / "trajectory.png")
    files = ["summary.json", "trajectory.csv", "trajectory.png"]
    if result.records:
        files.insert(2, "certificates.jsonl")
    if gif:
        anim = write_animation(result.frames, out / "episode", fps=scenario.policy_frequency,
                               captions=frame_captions(result))
        files.append(anim.name)
    return summary, files


def _finite(x):
    """``x`` with non-finite floats replaced by None (strict JSON has no NaN/Infinity)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


#: The files a run writes (removed first when --force reuses a directory).
RUN_FILES = ("summary.json", "trajectory.csv", "certificates.jsonl", "trajectory.png",
             "episode.gif", "episode.mp4")


def _run_with_progress(scenario, seed, controller, adversary, gif, quiet=False):
    from tqdm import tqdm

    from scenarios.episode import run_episode

    desc = f"{scenario.name} seed {seed}"
    tty = sys.stderr.isatty()
    with tqdm(total=scenario.steps, desc=desc, unit="step", file=sys.stderr, disable=quiet,
              dynamic_ncols=True, leave=False, mininterval=0.1 if tty else 5.0) as bar:
        def progress(k: int) -> None:
            bar.update(k - bar.n)

        # keep stdout for our own output (--json): whatever a library prints goes to stderr
        with contextlib.redirect_stdout(sys.stderr):
            return run_episode(scenario, seed, controller=controller, adversary=adversary,
                               gif=gif, progress=progress)


def format_summary(s: dict, out: Path, files: list[str]) -> str:
    """A short readable summary of a run."""
    cfg = s.get("config", {})
    head = f"{s['scenario']} (seed {s['seed']}, controller {s['controller']}, " \
           f"adversary {s['adversary']}, {s['steps']} of {cfg.get('steps', '?')} steps)"
    if s["collided"]:
        outcome = f"COLLISION after {s['steps']} steps"
    elif s["robustness"] < 0:
        outcome = "no collision, but the specification was violated"
    else:
        outcome = "safe: the specification held at every step"
    lines = [head, f"  outcome     {outcome}"]
    if not s.get("feasible_start", True):
        lines.append("  start       no safe controller exists from the start state (none "
                     "proven at step 0): the run fell back to full braking")
    lines.append(f"  min gap     {s['min_gap']:.2f} m  (d_safe {cfg.get('d_safe', '?')} m)")
    lines.append(f"  robustness  {s['robustness'] + 0.0:.3f}  of G({s.get('phi', 'phi')})")
    counts = ", ".join(f"{k} {v}" for k, v in s.get("verdicts", {}).items())
    lines.append(f"  verdicts    {counts}")
    if s.get("controller_kind") == "user":
        lines.append(f"  certified   none: {s['steps']} steps of a user controller "
                     "(uncertified)")
    if s.get("controller") == "rhc":
        lines.append(f"  certified   {s.get('certified_steps', 0)} of {s['steps']} steps "
                     f"(re-check with `rhsim audit {out}`)")
        if not s.get("reproducible", True):
            lines.append(f"  WARNING     {s.get('reproducibility')}")
    lat = s["step_latency_ms"]
    lines.append(f"  latency     median {lat['median']:.1f} ms, p95 {lat['p95']:.1f} ms, "
                 f"max {lat['max']:.1f} ms per step  ({s.get('oracle_calls', 0)} oracle calls)")
    lines.append(f"  files       {out}/  ({', '.join(files)})")
    return "\n".join(lines)
