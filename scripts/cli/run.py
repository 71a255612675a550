"""``rhsim run``: one closed-loop episode.

``rhsim run SCENARIO`` (a bundled name or a scenario file) runs
:func:`scenarios.episode.run_episode` with a progress bar on stderr and writes ``summary.json``,
``trajectory.csv`` and ``trajectory.png`` (``episode.mp4`` or ``episode.gif`` with ``--gif``)
into ``--out`` (default: a fresh ``runs/SCENARIO-SEED``, then ``runs/SCENARIO-SEED-1``, ...;
an existing non-empty ``--out`` is refused unless ``--force``). ``--json`` prints the summary as
one JSON object on stdout (plus ``"out"``, the directory); anything a library prints while the
episode runs is sent to stderr, so stdout stays parseable.

Bad input (an unknown scenario, adversary, controller or setting, a malformed ``KEY=VALUE``,
missing or malformed run files, user code that fails while it is imported or built) is a
:class:`synth.errors.ProblemError`: exit status 2 with a one-line message that lists what is
known. User code that fails during the episode (raises, calls ``sys.exit``, overruns
``--user-timeout`` or returns something that is not an acceleration) makes a **failed run**:
exit status 1, one line naming the object, the call and the file and line, and the steps it
ran written as a run whose ``summary.json`` has ``"status": "failed"`` and ``"failure"``.
``--debug`` also prints the user code's traceback.

Nothing is lost (:class:`RunDir`): the run directory is locked while a run writes it (a
second ``rhsim run`` into it is refused), the default ``runs/SCENARIO-SEED`` is claimed under
that lock (concurrent runs take different folders), and the files are written into a hidden
sibling folder first and moved into place only once all are written, so ``--force`` replaces
an old run only when the new one succeeded.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import shutil
import sys
import tempfile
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
                   help="write into an existing non-empty --out: its run files are replaced "
                   "once the new run succeeded (a failed new run leaves the old one intact and "
                   "its own files in DIR.failed)")
    p.add_argument("--gif", "--video", dest="gif", action="store_true",
                   help="also render the road as an animation: episode.mp4 when imageio-ffmpeg "
                   "is installed (pip install 'rhsim[video]'), else episode.gif (needs "
                   "SDL_VIDEODRIVER unset or offscreen)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON object on stdout")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar, and only the run directory on stdout")
    p.add_argument("--user-timeout", type=float, default=None, metavar="SECONDS",
                   help="wall-clock limit of each call into a user controller or adversary "
                   "(import, build, reset, act, ...; default 5 s, scenarios.controllers."
                   "USER_TIMEOUT_S)")
    p.add_argument("--debug", action="store_true",
                   help="on an error in user code, also print its traceback")
    p.set_defaults(func=cmd_run)


def _default_timeout() -> float:
    from scenarios.controllers import USER_TIMEOUT_S

    return USER_TIMEOUT_S


# ============================================================================ run


#: The settings whose empty text means something: no objective, the family's guarantee or
#: assumption (``--set objective=`` turns a bundled scenario's objective off).
EMPTY_MEANS = ("objective", "minimize", "guarantee", "assume")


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


#: Exit status of a run that started but failed (user code failed mid-episode); bad input
#: is 2 (scripts.cli.app).
EXIT_FAILED_RUN = 1


def cmd_run(args) -> int:
    from scenarios.controllers import check_user_timeout

    if _is_lane_change(args.scenario):  # scenarios.lanechange: its own episode
        from scripts.cli.lane_change import cmd_run_lane_change
        return cmd_run_lane_change(args, _out_dir, parse_settings, _finite)
    timeout = check_user_timeout(args.user_timeout if args.user_timeout is not None
                                 else _default_timeout())
    scenario, adversary = _resolve(args, timeout)
    with _out_dir(args, scenario) as rundir:
        result = _run_with_progress(scenario, args.seed, args.controller, adversary, args.gif,
                                    quiet=args.quiet, user_timeout=timeout)
        summary, files = _write_run(result, rundir.staging(), scenario, args.gif)
        out = rundir.commit(failed=result.failure is not None)
    if args.json:
        print(json.dumps(_finite({**summary, "out": str(out)}), allow_nan=False, default=str))
    elif args.quiet:
        print(out)
    elif result.failure is None:
        print(format_summary(summary, out, files, start=_start_lines(result, scenario)))
    if result.failure is not None:
        if args.debug and result.failure_traceback:
            print(result.failure_traceback, file=sys.stderr, end="")
        kept = (f"the old run in {rundir.out} is kept, " if out != rundir.out else "")
        print(f"rhsim run: error: the run failed at {result.failure}; {kept}the "
              f"{result.steps} step(s) it ran are in {out} (summary.json: status failed)",
              file=sys.stderr)
        return EXIT_FAILED_RUN
    return 0


def _is_lane_change(text: str) -> bool:
    from scenarios.lanechange import is_lane_change

    return is_lane_change(str(text))


def _resolve(args, timeout: float):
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
    checks.check_user_code(scenario, args.controller, adversary, timeout)
    if args.gif:  # before any work: a driver that cannot render is bad input
        from scenarios.render import check_render_driver

        try:
            check_render_driver()
        except ProblemError as exc:
            raise ProblemError(f"--gif: {exc}") from None
    checks.seed(args.seed)
    return scenario, adversary


def _out_dir(args, scenario) -> RunDir:
    """The run's directory, locked: ``--out`` (refused if another run holds it, or if it is
    not empty without ``--force``), else the first free ``runs/SCENARIO-SEED[-i]``."""
    if args.out is not None:
        if not str(args.out).strip():  # Path("") would be "."
            raise checks.InputError("--out: expected a directory, got an empty string")
        return RunDir.explicit(Path(args.out), force=args.force)
    # a fresh folder per run: never a silent overwrite
    return RunDir.fresh(Path("runs") / f"{scenario.name}-{args.seed}")


class RunDir:
    """A run's output directory, held for the duration of one run; a context manager.

    **Lock.** ``.NAME.lock`` beside the directory is ``flock``-ed (exclusive, non-blocking)
    from before the directory is checked until the run's files are in place, so a second run
    into the same directory is refused instead of both writing it; the OS releases the lock
    of a killed run. The file is removed afterwards, and a lock taken on a file that was
    removed meanwhile is retaken (its inode is compared with the path's).

    **Staging.** The files are written into a fresh hidden sibling ``.NAME.partial-XXXX``
    (:meth:`staging`), on the same file system. :meth:`commit` then moves each into the
    directory with ``os.replace`` (atomic per file) and removes the old run's files the new
    run did not write (an animation, certificates); files that are not a run's are never
    touched. So until a run has written all its files, an old run in the directory is intact.
    A run that *failed* (user code failed mid-episode) over an old run leaves the old run as
    it is and moves its own partial files to the sibling ``NAME.failed`` (``NAME.failed-1``,
    ...); into an empty directory it is committed like any run (its ``summary.json`` says
    failed). An exception (an internal error, Ctrl-C) removes the staging folder, and the
    directory too if this run created it.
    """

    def __init__(self, out: Path, lock: _Lock, created: bool, had_run: bool):
        self.out, self._lock, self.created, self.had_run = out, lock, created, had_run
        self._staging: Path | None = None
        self.committed = False

    @classmethod
    def explicit(cls, out: Path, force: bool) -> RunDir:
        if not str(out).strip():
            raise checks.InputError("--out: expected a directory, got an empty string")
        if out.exists() and not out.is_dir():
            raise checks.InputError(f"--out: {out} exists and is not a directory")
        _make_parent(out)
        lock = _Lock.take(out)
        if lock is None:
            raise checks.InputError(f"--out: {out} is being written by another rhsim run (it "
                                    f"holds {_Lock.path(out)}); wait for it to finish or "
                                    "choose another directory")
        try:
            existed = out.is_dir()
            had_run = existed and _has_files(out)
            if had_run and not force:
                raise checks.InputError(f"--out: {out} exists and is not empty; choose another "
                                        "directory, leave out --out for a fresh one, or add "
                                        "--force to replace its run files")
            checks.output_dir(out, "--out")  # created now, so a bad one costs no episode
        except BaseException:
            lock.release()
            raise
        return cls(out, lock, not existed, had_run)

    @classmethod
    def fresh(cls, base: Path) -> RunDir:
        """The first of ``base``, ``base-1``, ... that is free (missing or an empty
        directory) and not held by another run; claimed under its lock, so concurrent runs
        take different folders."""
        _make_parent(base)
        for i in range(100_000):
            candidate = base if i == 0 else base.with_name(f"{base.name}-{i}")
            if candidate.exists() and (not candidate.is_dir() or _has_files(candidate)):
                continue
            lock = _Lock.take(candidate)
            if lock is None:
                continue  # another run is using it
            if candidate.exists() and (not candidate.is_dir() or _has_files(candidate)):
                lock.release()  # filled between our look and our lock
                continue
            try:
                existed = candidate.is_dir()
                checks.output_dir(candidate, "--out")
            except BaseException:
                lock.release()
                raise
            return cls(candidate, lock, not existed, False)
        raise checks.InputError(f"--out: no free directory {base}-N in 100000 tries; pass "
                                "--out DIR")

    def staging(self) -> Path:
        """The hidden sibling folder the run writes its files into (created on first use)."""
        if self._staging is None:
            where, stem = _side(self.out)
            self._staging = Path(tempfile.mkdtemp(prefix=f"{stem}.partial-", dir=where))
        return self._staging

    def commit(self, failed: bool = False) -> Path:
        """Move the staged files into place (class docstring); the directory they are in."""
        staged = self.staging()
        if failed and self.had_run:
            dest = _free_sibling(self.out, "failed")
            os.rename(staged, dest)
            self._staging, self.committed = None, True
            return dest
        written = [name for name in RUN_FILES if (staged / name).exists()]
        for name in written:
            os.replace(staged / name, self.out / name)
        for name in set(RUN_FILES) - set(written):  # the old run's files this run did not write
            if (self.out / name).is_file():
                (self.out / name).unlink()
        shutil.rmtree(staged, ignore_errors=True)
        self._staging, self.committed = None, True
        return self.out

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self._staging is not None:
                shutil.rmtree(self._staging, ignore_errors=True)
            if not self.committed and self.created:
                with contextlib.suppress(OSError):
                    self.out.rmdir()  # only if empty
        finally:
            self._lock.release()


class _Lock:
    """An exclusive ``flock`` on ``.NAME.lock`` beside a directory (:class:`RunDir`)."""

    def __init__(self, fd: int, path: Path):
        self.fd, self.lock_path = fd, path

    @staticmethod
    def path(d: Path) -> Path:
        where, stem = _side(d)
        return where / f"{stem}.lock"

    @classmethod
    def take(cls, d: Path) -> _Lock | None:
        """The lock of ``d``, or None if another process holds it."""
        path = cls.path(d)
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise checks.InputError(f"--out: cannot create the lock file {path}: "
                                        f"{exc.strerror or exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    return None
                raise
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return cls(fd, path)
            os.close(fd)  # the holder removed it while we waited: take the new one

    def release(self) -> None:
        if self.fd < 0:
            return
        with contextlib.suppress(OSError):
            self.lock_path.unlink()
        os.close(self.fd)
        self.fd = -1


#: The names a run's lock and staging folder take inside its directory (:func:`_side`).
INSIDE = ".rhsim-run"


def _side(d: Path) -> tuple[Path, str]:
    """Where the lock file and the staging folder of directory ``d`` go, and their name stem:
    beside it (``.NAME.lock``, ``.NAME.partial-XXXX``, the path resolved, so ``.`` and a
    symlink name the real folder), or inside it (``.rhsim-run.lock``, ...) when its parent is
    not writable (``--out /output`` in a container) and ``d`` is an existing directory."""
    real = d.resolve()
    parent = real.parent
    if real.is_dir() and (real == parent or not os.access(parent, os.W_OK | os.X_OK)):
        return real, INSIDE
    return parent, f".{real.name}"


def _has_files(d: Path) -> bool:
    """``d`` holds something other than a run's own lock or staging folder."""
    return any(not p.name.startswith(INSIDE + ".") for p in d.iterdir())


def _make_parent(out: Path) -> None:
    parent = out.parent if str(out.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise checks.InputError(f"--out: cannot create {out}: {parent} is not a directory")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise checks.InputError(f"--out: cannot create the directory {parent}: "
                                f"{exc.strerror or exc}") from None


def _free_sibling(out: Path, suffix: str) -> Path:
    for i in range(100_000):
        cand = out.with_name(f"{out.name}.{suffix}" + (f"-{i}" if i else ""))
        if not cand.exists():
            return cand
    raise checks.InputError(f"--out: no free name {out}.{suffix}-N")


def _write_run(result, out: Path, scenario, gif: bool) -> tuple[dict, list[str]]:
    """The run's files (summary, trajectory, certificates, figure, animation): the summary
    and the names written."""
    from scripts.plots.animation import frame_captions, write_animation
    from scripts.plots.trajectory import plot_trajectory

    result.write(out)
    summary = result.summary()
    files = ["summary.json", "trajectory.csv"]
    if result.steps:  # a failed run may have no step to draw
        plot_trajectory(out / "trajectory.csv", summary, out / "trajectory.png")
        files.append("trajectory.png")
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


def _run_with_progress(scenario, seed, controller, adversary, gif, quiet=False,
                       user_timeout=None):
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
                               gif=gif, progress=progress,
                               user_timeout=user_timeout or _default_timeout())


def _start_lines(result, scenario) -> list[str] | None:
    """Why step 0 fell back, from its record (:mod:`scripts.cli.explain`); None if it did
    not."""
    from scripts.cli.explain import explain_start

    if not result.records or result.records[0].verdict != "fallback":
        return None
    return explain_start(result.records[0], scenario, scenario.to_dict())


def format_summary(s: dict, out: Path, files: list[str],
                   start: list[str] | None = None) -> str:
    """A short readable summary of a run; ``start``: why step 0 fell back
    (:func:`scripts.cli.explain.explain_start`), for a run that did."""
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
        lines += [f"  {'start' if i == 0 else '':<11} {text}" for i, text in
                  enumerate(start or ["nothing certified at step 0: the uncertified safe "
                                      "action was played (why: summary.json notes)"])]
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
        if s.get("assumption_broken_steps"):
            from scripts.cli.explain import not_covered_line

            lines.append(f"  {not_covered_line(s['assumption_broken_steps'])}")
    lat = s["step_latency_ms"]
    lines.append(f"  latency     median {lat['median']:.1f} ms, p95 {lat['p95']:.1f} ms, "
                 f"max {lat['max']:.1f} ms per step  ({s.get('oracle_calls', 0)} oracle calls)")
    lines.append(f"  files       {out}/  ({', '.join(files)})")
    return "\n".join(lines)

