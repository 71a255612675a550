"""``rhsim sweep``: many episodes (seeds x adversaries x grid points) on a process pool or Ray.

Every combination of a seed, an adversary and a grid point is one episode: a pure function of
(scenario config, seed) (docs/design.md), run by :func:`run_one` wherever the backend puts it,
which returns one flat CSV row. The sweep writes into ``DIR`` (default ``runs/sweep-SCENARIO``):

``results.csv``
    One row per episode: its parameters (``scenario, seed, adversary, controller``), one column
    per scenario setting (every field of :class:`scenarios.library.Scenario`, after ``--set``
    and the grid point, so the row says exactly what ran), ``status`` (``ok`` or ``failed``),
    ``error`` (``Type: message`` of a failed episode), ``trajectory`` (the episode's run
    directory with ``--keep-trajectories``, for ``rhsim plot``) and the episode's
    flattened summary (latency median/p95/max and verdict counts as columns). Rows are appended
    and flushed as episodes finish; a completed sweep rewrites the file sorted by episode key.
``report.md``
    Safety rate, robustness, min gap and latency per adversary and grid point, and the
    command that produced it.
``outcome.png``, ``latency.png``
    The outcome map (a heat map of the safety rate, annotated with the median robustness, over
    one or two grid keys; a bar chart otherwise) and a histogram of the episodes' median step
    latencies.

Resume semantics. An episode's key is (scenario name, seed, adversary, controller, every
setting), so re-running with a changed ``--set`` or grid runs *new* episodes rather than silently
reusing old ones (the old rows stay in ``results.csv`` but are not in the report). Re-running
the same command skips every episode with an ``ok`` row and **retries failed ones** (a failure
may be transient: a killed worker, a timeout); a deterministic failure simply fails again and
its row is replaced. A truncated last line (a sweep killed mid-write) is dropped. A
``results.csv`` whose columns differ (another version of rhsim) is refused with a message.

Controllers. ``--controller rhc,idm`` (or a user's ``module:attr``) runs every episode once
per controller; the report and plots then group by controller and adversary.

Backends. ``process`` (default) is a :class:`concurrent.futures.ProcessPoolExecutor` with the
``forkserver`` start method, the server preloading :mod:`scenarios.episode` so workers start
without re-importing highway-env (``fork`` from a process that has used Z3 is unsafe; see
BENCHMARKS.md for measured start-up costs); ``--workers 1`` runs in-process. ``ray`` needs the
extra (``pip install rhsim[ray]``); it connects to ``--address`` or starts a local Ray with
``num_cpus=workers`` and shuts it down at the end. Rows are identical whichever backend runs
them, except the timing columns (:data:`TIMING_COLUMNS`).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from scripts.checks import MAX_SEED
from scripts.cli import UsageError

BACKENDS = ("process", "ray")
START_METHOD = "forkserver"
PRELOAD = ["scenarios.episode"]

VERDICT_COLUMNS = ("dominant", "reactive", "shifted", "fallback", "idm")
KEY_COLUMNS = ("scenario", "seed", "adversary", "controller")
SUMMARY_COLUMNS = (
    "collided", "min_gap", "robustness", "satisfied", "steps", "feasible_start",
    "latency_median_ms", "latency_p95_ms", "latency_max_ms",
    *(f"verdict_{v}" for v in VERDICT_COLUMNS),
    "oracle_calls", "final_speed", "mean_speed", "wall_s",
)
#: Episodes of one sweep (seeds x adversaries x grid points): each is a closed-loop run of
#: seconds to minutes, and results.csv is rewritten whole on every resume.
MAX_EPISODES = 100_000
_BOOL_COLUMNS = ("collided", "satisfied", "feasible_start")
_INT_COLUMNS = ("steps", "oracle_calls", *(f"verdict_{v}" for v in VERDICT_COLUMNS))
TIMING_COLUMNS = ("latency_median_ms", "latency_p95_ms", "latency_max_ms", "wall_s")
"""Columns that depend on the machine and its load, not on (config, seed)."""


def setting_columns() -> list[str]:
    """One column per scenario setting (every field but ``name`` and ``adversary``, which
    are key columns)."""
    from dataclasses import fields

    from scenarios.library import Scenario

    return [f.name for f in fields(Scenario) if f.name not in ("name", "adversary")]


def columns(grid_keys: Sequence[str] = ()) -> list[str]:
    """The ``results.csv`` header (the same for every sweep: the grid keys are settings)."""
    return [*KEY_COLUMNS, *setting_columns(), "status", "error", "trajectory",
            *SUMMARY_COLUMNS]


# ============================================================================ parsing


def parse_seeds(text: str) -> list[int]:
    """``A:B`` (half-open), ``A:B:step``, ``A`` and comma lists of these, in order, without
    duplicates: ``"0:3,10"`` -> ``[0, 1, 2, 10]``."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            nums = [int(p) for p in part.split(":")]
        except ValueError:
            raise UsageError(f"--seeds {text!r}: {part!r} is not an integer, A:B or A:B:step")\
                from None
        if any(not 0 <= n <= MAX_SEED for n in nums[:2]):
            raise UsageError(f"--seeds {text!r}: {part!r}: seeds must be integers in "
                             f"0..{MAX_SEED}")
        if len(nums) == 1:
            seeds.append(nums[0])
            continue
        if len(nums) > 3 or (len(nums) == 3 and nums[2] <= 0):
            raise UsageError(f"--seeds {text!r}: {part!r} must be A:B or A:B:step with step >= 1")
        rng = range(*nums)
        if not rng:
            raise UsageError(f"--seeds {text!r}: {part!r} is empty (A:B is half-open, need A < B)")
        if len(seeds) + len(rng) > MAX_EPISODES:
            raise UsageError(f"--seeds {text!r}: {len(seeds) + len(rng)} seeds, over the limit "
                             f"of {MAX_EPISODES} episodes per sweep")
        seeds.extend(rng)
    return list(dict.fromkeys(seeds))


def parse_assignments(items: Iterable[str], option: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"{option} {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


@dataclass(frozen=True)
class Task:
    """One episode to run: everything :func:`run_one` needs (picklable)."""

    scenario: object  # scenarios.library.Scenario, with the adversary, grid point and --set
    seed: int
    controller: str
    params: dict  # the key columns and every setting (canonical text)
    keep: str | None = None  # the episode's run directory (--keep-trajectories)

    @property
    def key(self) -> tuple[str, ...]:
        return episode_key(self.params)


def episode_key(row: dict) -> tuple[str, ...]:
    """The resume key of a row or task: the parameters and every setting."""
    skip = {"status", "error", "trajectory", *SUMMARY_COLUMNS}
    return tuple(f"{k}={row[k]}" for k in row if k not in skip)


def setting_params(scenario) -> dict[str, str]:
    """Every setting of ``scenario`` as its results.csv cell."""
    return {k: _fmt(getattr(scenario, k)) for k in setting_columns()}


def episode_dir(params: dict) -> str:
    """A readable, unique directory name for an episode kept with --keep-trajectories."""
    import re

    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:8]
    ctrl = params["controller"].rsplit("/", 1)[-1]
    name = f"{ctrl}_{params['adversary'].rsplit('/', 1)[-1]}_seed{params['seed']}"
    name = re.sub(r"[^A-Za-z0-9.=+-]+", "_", name)[:80]
    return f"{name}_{digest}"


@dataclass
class Plan:
    """A validated sweep: the base scenario and the episodes, in key order."""

    scenario_name: str
    grid_keys: list[str]
    grid_values: dict[str, list[str]]
    adversaries: list[str]
    seeds: list[int]
    controller: str  # the controllers, comma-separated
    tasks: list[Task]
    controllers: list[str] = field(default_factory=list)

    def label(self, controller: str, adversary: str) -> str:
        """The row label of a group: the adversary, with the controller when several."""
        if len(self.controllers) <= 1:
            return adversary
        return f"{controller.rsplit('/', 1)[-1]} vs {adversary}"  # a user file by its name

    @property
    def labels(self) -> list[str]:
        cs = self.controllers or [self.controller]
        return [self.label(c, a) for c in cs for a in self.adversaries]


def make_plan(scenario_name: str, *, seeds: Sequence[int], adversaries: Sequence[str] | None,
              grid: dict[str, list[str]] | None = None, settings: dict[str, str] | None = None,
              controller: str | Sequence[str] = "rhc", keep: str | Path | None = None) -> Plan:
    """Validate everything up front (bad input raises ProblemError/UsageError, exit 2) and
    list the episodes: seeds x adversaries x grid points (grid keys in the order given)."""
    from scenarios.controllers import is_user_ref
    from scenarios.episode import CONTROLLERS, adversary_names
    from scenarios.library import resolve_scenario

    grid, settings = dict(grid or {}), dict(settings or {})
    ctrls = [c.strip() for c in controller.split(",")] if isinstance(controller, str) \
        else [str(c).strip() for c in controller]
    if not ctrls or any(not c for c in ctrls) or len(set(ctrls)) != len(ctrls):
        raise UsageError(f"--controller {controller!r}: expected NAME[,NAME...] without "
                         "empty or repeated names")
    ctrls = [_user_path(c) for c in ctrls]
    for c in ctrls:
        if c not in CONTROLLERS and not is_user_ref(c):
            raise UsageError(f"unknown controller {c!r}; known: {', '.join(CONTROLLERS)}, or "
                             "your own module:attr or path/to/file.py:attr")
    base = resolve_scenario(scenario_name).with_settings(settings)
    known = adversary_names()
    advs = list(adversaries) if adversaries else [base.adversary]
    if advs == ["all"]:
        advs = known
    advs = [_user_path(a) for a in advs]
    for a in advs:
        if a not in known and not is_user_ref(a):
            raise UsageError(f"unknown adversary {a!r}; known adversaries: "
                             f"{', '.join(known)} (or all, or your own module:attr)")
    from scripts.run_cli import check_user_code

    for c in ctrls:
        for a in advs:
            check_user_code(base, c, a)  # a bad reference fails now, not in every episode
    if "adversary" in grid:
        raise UsageError("use --adversary NAME,... (or all) rather than --grid adversary=...")
    both = sorted(set(grid) & set(settings))
    if both:
        raise UsageError(f"{', '.join(both)} given both with --grid and --set")
    canon: dict[str, list[str]] = {}
    for key, values in grid.items():
        if not values or any(v == "" for v in values):
            raise UsageError(f"--grid {key}: expected KEY=V1,V2,... with non-empty values")
        canon[key] = []
        for v in values:
            s = base.with_settings({key: v})  # unknown keys list the known ones
            c = str(getattr(s, key))
            if c in canon[key]:
                raise UsageError(f"--grid {key}: value {v!r} given twice")
            canon[key].append(c)
    keys = list(canon)
    n = len(seeds) * len(advs) * math.prod(len(v) for v in canon.values())
    if n > MAX_EPISODES:
        raise UsageError(f"{n} episodes ({len(seeds)} seeds x {len(advs)} adversaries x grid), "
                         f"over the limit of {MAX_EPISODES} per sweep")
    n *= len(ctrls)
    if n > MAX_EPISODES:
        raise UsageError(f"{n} episodes (x {len(ctrls)} controllers), over the limit of "
                         f"{MAX_EPISODES} per sweep")
    tasks = []
    for seed in seeds:
        for ctrl in ctrls:
            for adv in advs:
                for point in itertools.product(*(canon[k] for k in keys)):
                    sc = base.with_settings({"adversary": adv,
                                             **dict(zip(keys, point, strict=True))})
                    params = {"scenario": base.name, "seed": str(seed), "adversary": adv,
                              "controller": ctrl, **setting_params(sc)}
                    kdir = None if keep is None else str(Path(keep) / episode_dir(params))
                    tasks.append(Task(sc, int(seed), ctrl, params, kdir))
    return Plan(base.name, keys, canon, advs, list(seeds), ",".join(ctrls), tasks, ctrls)


def _user_path(ref: str) -> str:
    """A user reference ``file.py:attr`` with the file made absolute (workers may run
    elsewhere); names and ``module:attr`` unchanged."""
    where, sep, attr = ref.rpartition(":")
    if sep and (where.endswith(".py") or "/" in where) and Path(where).is_file():
        return f"{Path(where).resolve()}:{attr}"
    return ref


# ============================================================================ one episode


def _fmt(x) -> str:
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return repr(x)
    return "" if x is None else str(x)


def run_one(task: Task) -> dict[str, str]:
    """Run one episode and return its CSV row (strings). Never raises for an episode's own
    error: a failed episode is a row with ``status=failed`` and ``error="Type: message"``."""
    from scenarios.episode import run_episode

    row = dict(task.params)
    row["trajectory"] = ""
    t0 = time.perf_counter()
    try:
        result = run_episode(task.scenario, task.seed, controller=task.controller,
                             adversary=task.scenario.adversary)
        s = result.summary()
        if task.keep is not None:
            result.write(Path(task.keep))  # summary.json, trajectory.csv (rhsim plot DIR)
            row["trajectory"] = task.keep
    except Exception as exc:  # noqa: BLE001 -- recorded in the row, the sweep goes on
        msg = " ".join(str(exc).split())
        row.update(status="failed", error=f"{type(exc).__name__}: {msg}"[:500])
        row.update({c: "" for c in SUMMARY_COLUMNS})
        row["wall_s"] = _fmt(time.perf_counter() - t0)
        return row
    lat, verdicts = s["step_latency_ms"], s["verdicts"]
    flat = {
        "collided": s["collided"], "min_gap": s["min_gap"], "robustness": s["robustness"],
        "satisfied": s["satisfied"], "steps": s["steps"], "feasible_start": s["feasible_start"],
        "latency_median_ms": lat["median"], "latency_p95_ms": lat["p95"],
        "latency_max_ms": lat["max"],
        **{f"verdict_{v}": verdicts.get(v, 0) for v in VERDICT_COLUMNS},
        "oracle_calls": s["oracle_calls"], "final_speed": s["final_speed"],
        "mean_speed": s["mean_speed"], "wall_s": time.perf_counter() - t0,
    }
    row.update(status="ok", error="")
    row.update({k: _fmt(v) for k, v in flat.items()})
    return row


def failed_row(task: Task, exc: BaseException) -> dict[str, str]:
    """The row of an episode whose worker died (the pool broke) or whose result was lost."""
    row = dict(task.params)
    row["trajectory"] = ""
    msg = " ".join(str(exc).split())
    row.update(status="failed", error=f"{type(exc).__name__}: {msg}"[:500])
    row.update({c: "" for c in SUMMARY_COLUMNS})
    return row


# ============================================================================ results.csv


class ResultsFile:
    """``results.csv``: read (dropping a truncated last line), compacted, appended, sorted."""

    def __init__(self, path: Path, header: list[str]):
        self.path, self.header = path, header
        self._fh = None

    def load(self) -> list[dict[str, str]]:
        """Existing rows, one per key (the last wins). Refuses another sweep's columns."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return []
        with self.path.open(newline="") as fh:
            text = fh.read()
        lines = list(csv.reader(io.StringIO(text)))
        if not lines:
            return []
        if lines[0] != self.header:
            raise UsageError(
                f"{self.path} holds another sweep (columns {', '.join(lines[0][:8])}, ...; "
                f"this sweep has {', '.join(self.header[:8])}, ...): use another --out "
                "or remove the file")
        complete = text.endswith("\n")
        rows: dict[tuple, dict[str, str]] = {}
        for i, cells in enumerate(lines[1:], start=1):
            if len(cells) != len(self.header) or (i == len(lines) - 1 and not complete):
                continue  # a torn row from an interrupted write
            row = dict(zip(self.header, cells, strict=True))
            if row["status"] not in ("ok", "failed"):
                continue
            if row["status"] == "ok" and not valid_ok_row(row):
                continue  # a corrupted row is re-run, never trusted
            rows[episode_key(row)] = row
        return list(rows.values())

    def rewrite(self, rows: Iterable[dict[str, str]]) -> None:
        """Replace the file atomically with ``rows`` (write a temporary file, then rename)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as fh:
            wr = csv.DictWriter(fh, self.header, lineterminator="\n")
            wr.writeheader()
            wr.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def append(self, row: dict[str, str]) -> None:
        if self._fh is None:
            self._fh = self.path.open("a", newline="")
            self._writer = csv.DictWriter(self._fh, self.header, lineterminator="\n")
        self._writer.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def valid_ok_row(row: dict[str, str]) -> bool:
    """Every cell of an "ok" row parses as its column's type (a seed, booleans, counts,
    numbers), so a report over it cannot crash on a corrupted cell."""
    try:
        if not 0 <= int(row["seed"]) <= MAX_SEED:
            return False
        for c in SUMMARY_COLUMNS:
            v = row[c]
            if c in _BOOL_COLUMNS:
                if v not in ("True", "False"):
                    return False
            elif c in _INT_COLUMNS:
                if int(v) < 0:
                    return False
            else:
                float(v)
    except (KeyError, TypeError, ValueError):
        return False
    return True


def sort_key(plan: Plan) -> Callable[[dict], tuple]:
    """Rows in plan order (seed, adversary, grid point); rows not in the plan after them."""
    order = {t.key: i for i, t in enumerate(plan.tasks)}

    def key(row: dict) -> tuple:
        k = episode_key(row)
        if k in order:
            return (0, order[k], ())
        return (1, 0, k)

    return key


# ============================================================================ backends


def _run_process(tasks: list[Task], workers: int, on_row: Callable[[dict], None]) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if workers == 1:
        for t in tasks:
            on_row(run_one(t))
        return
    ctx = mp.get_context(START_METHOD)
    if START_METHOD == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_watch_parent,
                             initargs=(os.getpid(),))
    try:
        futs = {ex.submit(run_one, t): t for t in tasks}
        for fut in as_completed(futs):
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 -- a dead worker (BrokenProcessPool)
                row = failed_row(futs[fut], exc)
            on_row(row)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a killed parent not yet reaped is a zombie: dead for our purposes
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _watch_parent(pid: int, interval: float = 1.0) -> None:
    """Pool initializer: a worker exits when the sweep's process is gone (say, killed with
    SIGKILL) instead of waiting forever for work; the forkserver then exits too."""
    import threading

    def watch() -> None:
        while _alive(pid):
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="rhsim-sweep-watch-parent", daemon=True).start()


def import_ray():
    try:
        import ray
    except ImportError:
        raise UsageError("--backend ray needs Ray: pip install 'rhsim[ray]'") from None
    return ray


def _run_ray(tasks: list[Task], workers: int, on_row: Callable[[dict], None],
             address: str | None = None) -> None:
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_one)
        refs = {remote.remote(t): t for t in tasks}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    row = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 -- a dead worker or lost object
                    row = failed_row(refs[ref], exc)
                on_row(row)
    finally:
        if started:
            ray.shutdown()


# ============================================================================ the sweep


@dataclass
class SweepOutcome:
    """What a sweep did: counts of this invocation and the plan's rows as in results.csv."""

    out: Path
    total: int
    ran: int
    skipped: int
    failed: int
    rows: list[dict[str, str]] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)


def run_sweep(plan: Plan, out: Path, *, workers: int = 1, backend: str = "process",
              address: str | None = None, progress: bool = True,
              command: str | None = None) -> SweepOutcome:
    """Run the plan's unfinished episodes into ``out`` and write the report and plots.

    One sweep at a time per directory: a second one is refused while the first holds the
    lock (an ``flock``, released by the OS even if the first is killed)."""
    if workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise UsageError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if backend == "ray":
        import_ray()  # fail before touching the output directory
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out / ".sweep.lock"):
        return _sweep(plan, out, workers, backend, address, progress, command)


@contextlib.contextmanager
def _exclusive(path: Path):
    import fcntl

    with path.open("a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"another sweep is writing {path.parent} (it holds {path.name}); "
                             "wait for it or use another --out") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _sweep(plan, out, workers, backend, address, progress, command) -> SweepOutcome:
    from tqdm import tqdm

    res = ResultsFile(out / "results.csv", columns())
    existing = res.load()
    done = {episode_key(r) for r in existing if r["status"] == "ok"}
    keep = [r for r in existing if r["status"] == "ok" or episode_key(r) not in
            {t.key for t in plan.tasks}]  # failed rows of this plan are retried
    res.rewrite(sorted(keep, key=sort_key(plan)))  # also drops a torn last line
    todo = [t for t in plan.tasks if t.key not in done]
    skipped = len(plan.tasks) - len(todo)
    if skipped and progress:
        print(f"rhsim sweep: {skipped} of {len(plan.tasks)} episodes already in {res.path}; "
              f"running {len(todo)}", file=sys.stderr)
    failed = 0
    bar = tqdm(total=len(plan.tasks), initial=skipped, unit="ep",
               desc=f"sweep {plan.scenario_name}", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)

    def on_row(row: dict) -> None:
        nonlocal failed
        res.append(row)
        failed += row["status"] != "ok"
        bar.update(1)
        if failed:
            bar.set_postfix(failed=failed)

    try:
        if todo:
            workers = min(workers, len(todo))
            if backend == "ray":
                _run_ray(todo, workers, on_row, address)
            else:
                _run_process(todo, workers, on_row)
    except KeyboardInterrupt:
        bar.close()
        res.close()
        n = sum(1 for _ in res.load()) - len(keep)
        print(f"rhsim sweep: interrupted after {n} of {len(todo)} episodes; the finished ones "
              f"are in {res.path}; run the same command again to resume", file=sys.stderr)
        raise
    finally:
        bar.close()
        res.close()
    rows = res.load()
    res.rewrite(sorted(rows, key=sort_key(plan)))
    keys = {t.key for t in plan.tasks}
    mine = sorted((r for r in rows if episode_key(r) in keys), key=sort_key(plan))
    files = write_report(plan, mine, out, command=command,
                         others=len(rows) - len(mine))
    return SweepOutcome(out, len(plan.tasks), len(todo), skipped, failed, mine,
                        [res.path, *files])


# ============================================================================ report


def _f(row: dict, col: str) -> float:
    v = row.get(col, "")
    return float(v) if v not in ("", None) else math.nan


def group_stats(plan: Plan, rows: list[dict]) -> list[dict]:
    """Per (adversary, grid point): counts, safety rate, robustness, gap, latency."""
    groups: dict[tuple, list[dict]] = {}
    for label in plan.labels:
        for point in itertools.product(*(plan.grid_values[k] for k in plan.grid_keys)):
            groups[(label, *point)] = []
    for r in rows:
        groups.setdefault((plan.label(r["controller"], r["adversary"]),
                           *(r[k] for k in plan.grid_keys)), []).append(r)
    stats = []
    for (adv, *point), rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        safe = [r["satisfied"] == "True" and r["collided"] == "False" for r in ok]
        rho = [_f(r, "robustness") for r in ok]
        stats.append({
            "adversary": adv, "point": dict(zip(plan.grid_keys, point, strict=True)),
            "episodes": len(rs), "failed": len(rs) - len(ok),
            "safety_rate": sum(safe) / len(ok) if ok else math.nan,
            "collisions": sum(r["collided"] == "True" for r in ok),
            "rho_min": min(rho) if ok else math.nan,
            "rho_median": statistics.median(rho) if ok else math.nan,
            "min_gap": min(_f(r, "min_gap") for r in ok) if ok else math.nan,
            "lat_median": statistics.median(_f(r, "latency_median_ms") for r in ok)
            if ok else math.nan,
            "lat_p95_max": max(_f(r, "latency_p95_ms") for r in ok) if ok else math.nan,
        })
    return stats


def _num(x: float, fmt: str = ".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def write_report(plan: Plan, rows: list[dict], out: Path, *, command: str | None = None,
                 others: int = 0) -> list[Path]:
    """``report.md``, ``outcome.png`` and ``latency.png`` for the plan's rows."""
    stats = group_stats(plan, rows)
    ok = [r for r in rows if r["status"] == "ok"]
    lines = [f"# Sweep: {plan.scenario_name}", ""]
    if command:
        lines += ["```", command, "```", ""]
    n_safe = sum(r["satisfied"] == "True" and r["collided"] == "False" for r in ok)
    lines += [
        f"{len(rows)} episodes ({len(plan.seeds)} seeds x {len(plan.adversaries)} adversaries"
        f" x {math.prod(len(v) for v in plan.grid_values.values())} grid points"
        f"{f' x {len(plan.controllers)} controllers' if len(plan.controllers) > 1 else ''}), "
        f"controller{'s' if len(plan.controllers) > 1 else ''} "
        f"`{plan.controller}`; {len(rows) - len(ok)} failed; "
        f"safe {n_safe} of {len(ok)} completed.", "",
        "Safety rate: fraction of completed episodes that satisfied phi at every step without "
        "a collision. Robustness: min over the run of rho(phi, t) [m or m/s]. Latency: per-step "
        "controller latency; median of the episodes' medians, and the largest episode p95.", "",
    ]
    head = ["adversary" if len(plan.controllers) <= 1 else "controller vs adversary",
            *plan.grid_keys, "episodes", "failed", "safety rate", "collisions",
            "robustness min", "robustness median", "min gap [m]", "latency median [ms]",
            "latency max p95 [ms]"]
    lines += ["| " + " | ".join(head) + " |",
              "|" + "|".join(["---"] * (1 + len(plan.grid_keys)) + ["---:"] * 9) + "|"]
    for s in stats:
        cells = [s["adversary"], *s["point"].values(), str(s["episodes"]), str(s["failed"]),
                 _num(s["safety_rate"], ".0%"), str(s["collisions"]), _num(s["rho_min"]),
                 _num(s["rho_median"]), _num(s["min_gap"]), _num(s["lat_median"]),
                 _num(s["lat_p95_max"])]
        lines.append("| " + " | ".join(cells) + " |")
    fails = [r for r in rows if r["status"] != "ok"]
    if fails:
        by_error: dict[str, list[dict]] = {}
        for r in fails:
            by_error.setdefault(r["error"], []).append(r)
        lines += ["", "## Failed episodes", "", "Re-running the command retries them.", "",
                  "| error | episodes | first (seed, adversary" +
                  "".join(f", {k}" for k in plan.grid_keys) + ") |", "|---|---:|---|"]
        for err, rs in by_error.items():
            r = rs[0]
            first = ", ".join([r["seed"], r["adversary"], *(r[k] for k in plan.grid_keys)])
            lines.append(f"| {err.replace('|', '/')} | {len(rs)} | {first} |")
    worst = min(ok, key=lambda r: _f(r, "robustness"), default=None)
    if worst is not None:
        lines += ["", f"Worst episode: seed {worst['seed']}, controller `{worst['controller']}`,"
                  f" adversary `{worst['adversary']}`, robustness {_num(_f(worst, 'robustness'))}"
                  + (f"; redraw it with `rhsim plot {worst['trajectory']}`"
                     if worst.get("trajectory") else
                     " (run with --keep-trajectories to keep every episode's trajectory)") + "."]
    if others:
        lines += ["", f"results.csv also holds {others} rows of other configurations "
                  "(another --set, seeds or grid), not in this report."]
    lines += ["", "Plots: `outcome.png` (safety rate by adversary and grid point, median "
              "robustness in each cell), `latency.png` (episodes' median step latency).", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, *plot_outcome(plan, stats, out / "outcome.png"),
            *plot_latency(plan, ok, out / "latency.png")]


def plot_outcome(plan: Plan, stats: list[dict], path: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = plan.grid_keys
    by = {(s["adversary"], *s["point"].values()): s for s in stats}
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="lightgrey")

    def cell_text(s):
        if s["episodes"] == s["failed"]:
            return "failed" if s["episodes"] else "-"
        return f"{s['safety_rate']:.0%}\nrho {s['rho_median']:.2g}"

    if 1 <= len(keys) <= 2:
        xs = plan.grid_values[keys[0]]
        if len(keys) == 1:
            panels, ys = [None], plan.labels
            ylabel = "adversary" if len(plan.controllers) <= 1 else "controller vs adversary"
        else:
            panels, ys, ylabel = plan.labels, plan.grid_values[keys[1]], keys[1]
        fig, axes = plt.subplots(1, len(panels), squeeze=False,
                                 figsize=(1.2 + 1.1 * len(xs) * len(panels),
                                          1.6 + 0.6 * len(ys)))
        for ax, panel in zip(axes[0], panels, strict=True):
            grid = np.full((len(ys), len(xs)), np.nan)
            for i, y in enumerate(ys):
                for j, x in enumerate(xs):
                    k = (y, x) if panel is None else (panel, x, y)
                    s = by[k]
                    grid[i, j] = s["safety_rate"]
                    ax.text(j, i, cell_text(s), ha="center", va="center", fontsize=8)
            im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1,
                           aspect="auto", origin="lower")
            ax.set_xticks(range(len(xs)), xs)
            ax.set_yticks(range(len(ys)), ys)
            ax.set_xlabel(keys[0])
            if ax is axes[0][0]:
                ax.set_ylabel(ylabel)
            if panel is not None:
                ax.set_title(f"adversary {panel}", fontsize=9)
        fig.colorbar(im, ax=axes[0].tolist(), label="safety rate", shrink=0.9)
    else:
        labels = [s["adversary"] + "".join(f"\n{k}={v}" for k, v in s["point"].items())
                  for s in stats]
        fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(stats) + 1.5), 3.6))
        rates = [0.0 if math.isnan(s["safety_rate"]) else s["safety_rate"] for s in stats]
        bars = ax.bar(range(len(stats)), rates,
                      color=[cmap(r) for r in rates])
        for b, s in zip(bars, stats, strict=True):
            ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 0.02, cell_text(s),
                    ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(stats)), labels, fontsize=7)
        ax.set_ylim(0, 1.25)
        ax.set_ylabel("safety rate")
    fig.suptitle(f"{plan.scenario_name} ({plan.controller}): safety rate, median robustness",
                 fontsize=10, y=1.04 if 1 <= len(keys) <= 2 else 0.98)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]


def plot_latency(plan: Plan, ok: list[dict], path: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    data = [[_f(r, "latency_median_ms") for r in ok
             if plan.label(r["controller"], r["adversary"]) == a] for a in plan.labels]
    allv = [v for d in data for v in d if v > 0]
    if allv:
        lo, hi = min(allv), max(allv)
        bins = np.geomspace(lo / 1.05, hi * 1.05, 25) if hi > lo * 1.2 else 10
        ax.hist([[max(v, lo) for v in d] for d in data], bins=bins, stacked=True,
                label=plan.labels)
        if hi > lo * 1.2:
            ax.set_xscale("log")
        ax.legend(fontsize=7, title="adversary", title_fontsize=7)
    else:
        ax.text(0.5, 0.5, "no completed episodes", ha="center", transform=ax.transAxes)
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode median step latency [ms]")
    ax.set_ylabel("episodes")
    ax.set_title(f"{plan.scenario_name} ({plan.controller}): {len(ok)} episodes", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]


# ============================================================================ CLI


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="run many episodes (seeds x adversaries x grid) on a pool or Ray",
        description="Run every combination of seed, adversary and grid point as an episode "
        "(a pure function of scenario config and seed); write results.csv, report.md and "
        "plots into --out. Re-running the same command skips finished episodes and retries "
        "failed ones.")
    p.add_argument("scenario", help="a bundled scenario (follow, stop-and-go, cut-in, platoon; see "
                   "rhsim list) or a scenario file FILE.toml")
    p.add_argument("--seeds", default="0:100",
                   help="A:B (half-open), A:B:step or a comma list (default 0:100)")
    p.add_argument("--adversary", action="append", default=None, metavar="NAME|all",
                   help="adversary (repeat or comma-separate; 'all' for every one; "
                   "default: the scenario's)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a scenario setting to vary (repeatable; the product is swept)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed scenario setting (repeatable)")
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
    p.set_defaults(func=cmd_sweep)


def canonical_command(args) -> str:
    parts = ["rhsim", "sweep", args.scenario, "--seeds", args.seeds]
    for a in args.adversary or []:
        parts += ["--adversary", a]
    for g in args.grid:
        parts += ["--grid", g]
    for s in args.settings:
        parts += ["--set", s]
    parts += ["--controller", args.controller, "--workers", str(args.workers),
              "--backend", args.backend]
    if args.keep_trajectories:
        parts += ["--keep-trajectories"]
    if args.address:
        parts += ["--address", args.address]
    parts += ["--out", str(args.out or default_out(args.scenario))]
    return shlex.join(parts)


def default_out(scenario: str) -> str:
    """runs/sweep-NAME, NAME the bundled name or the scenario file's stem."""
    return f"runs/sweep-{Path(scenario).stem if scenario.endswith('.toml') else scenario}"


def cmd_sweep(args) -> int:
    advs = None
    if args.adversary:
        advs = [a.strip() for item in args.adversary for a in item.split(",") if a.strip()]
        if "all" in advs:
            if len(advs) > 1:
                raise UsageError("--adversary all cannot be combined with names")
    grid: dict[str, list[str]] = {}
    for item in args.grid:
        key, sep, values = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--grid {item!r}: expected KEY=V1,V2,...")
        if key.strip() in grid:
            raise UsageError(f"--grid {key.strip()} given twice")
        grid[key.strip()] = [v.strip() for v in values.split(",")]
    from scripts import checks

    out_text = args.out if args.out is not None else default_out(args.scenario)
    keep = Path(out_text) / "episodes" if args.keep_trajectories else None
    plan = make_plan(args.scenario, seeds=parse_seeds(args.seeds), adversaries=advs, grid=grid,
                     settings=parse_assignments(args.settings, "--set"),
                     controller=args.controller, keep=keep)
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
