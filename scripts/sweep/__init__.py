"""The sweep (``rhsim sweep``, :mod:`scripts.cli.sweep`): many episodes (seeds x adversaries x
grid points) on a process pool or Ray.

Every combination of a seed, an adversary and a grid point is one episode: a pure function of
(scenario config, seed) (docs/design.md), run by :func:`scripts.sweep.episode.run_one`
wherever the backend puts it, which returns one flat CSV row. The sweep writes into ``DIR``
(default ``runs/sweep-SCENARIO``):

``results.csv``
    One row per episode: its parameters (``scenario, seed, adversary, controller``), one column
    per scenario setting (every field of :class:`scenarios.library.Scenario`, after ``--set``
    and the grid point, so the row says exactly what ran), ``status`` (``ok`` or ``failed``),
    ``error`` (``Type: message`` of a failed episode), ``trajectory`` (the episode's run
    directory with ``--keep-trajectories``, for ``rhsim plot``) and the episode's
    flattened summary (latency median/p95/max and verdict counts as columns). Rows are appended
    and flushed as episodes finish; a completed sweep rewrites the file sorted by episode key.
``report.md``
    Safety rate, robustness, min gap and latency per adversary and grid point; what the steps
    rest on (certified and fallback steps, infeasible starts, non-reproducible episodes; the
    headline's safe count says when some did not rest on certificates); and the command that
    produced it.
``groups.csv``
    The report's per-group figures, one row per (controller, adversary, grid point).
``outcome.png``, ``steps.png``, ``latency.png``
    The outcome map (a heat map of the safety rate, annotated with the median robustness, the
    certified share of the steps and any fallback steps / infeasible starts / non-reproducible
    episodes, over one or two grid keys; a bar chart otherwise), the steps by verdict per
    group, and a histogram of the episodes' median step latencies.

Resume semantics. An episode's key is (scenario name, seed, adversary, controller, every
setting), so re-running with a changed ``--set`` or grid runs *new* episodes rather than silently
reusing old ones (the old rows stay in ``results.csv`` but are not in the report). Re-running
the same command skips every episode with an ``ok`` row and **retries failed ones** (a failure
may be transient: a killed worker, a timeout); a deterministic failure simply fails again and
its row is replaced. A truncated last line (a sweep killed mid-write) is dropped. A
``results.csv`` whose columns differ (another version of rhsim) is refused with a message.

The lane change (``rhsim sweep lane-change``, :mod:`scenarios.lanechange`: its own episode)
is a sweep of its own kind (``Plan.kind``): its settings (the fields of
:class:`~scenarios.lanechange.LaneChange`) and its summary columns
(:data:`scripts.sweep.schema.LANE_CHANGE_SUMMARY_COLUMNS`: ``steps_run``, ``lane_changed``,
``lane_change_time``, ``violation_steps``, ``assumption_broken_steps``, ...), its car-1
adversaries, the controllers ``rhc`` and ``idm`` (IDM+MOBIL); report.md adds a table "The
lane change" and groups.csv its columns. A car-following sweep's columns are unchanged.

Controllers. ``--controller rhc,idm`` (or a user's ``module:attr``) runs every episode once
per controller; the report and plots then group by controller and adversary.

Backends. ``process`` (default) is a :class:`concurrent.futures.ProcessPoolExecutor` with the
``forkserver`` start method, the server preloading :mod:`scenarios.episode` so workers start
without re-importing highway-env (``fork`` from a process that has used Z3 is unsafe; see
BENCHMARKS.md for measured start-up costs); ``--workers 1`` runs in-process. ``ray`` needs the
extra (``pip install rhsim[ray]``); it connects to ``--address`` or starts a local Ray with
``num_cpus=workers`` and shuts it down at the end. Rows are identical whichever backend runs
them, except the timing columns (:data:`TIMING_COLUMNS`).

Modules: :mod:`.plan` (the tasks, validated), :mod:`.schema` (the columns),
:mod:`.episode` (one task, one row), :mod:`.store` (results.csv and the lock),
:mod:`.backends` (process pool, Ray), :mod:`.runner` (resume, run, report),
:mod:`.stats` and :mod:`.report` (report.md; the plots in :mod:`scripts.plots.sweep`).
"""

from scripts.sweep.backends import BACKENDS
from scripts.sweep.episode import failed_row, run_one
from scripts.sweep.plan import (
    MAX_EPISODES,
    Plan,
    Task,
    episode_dir,
    make_plan,
    parse_assignments,
    parse_seeds,
)
from scripts.sweep.runner import SweepOutcome, run_sweep
from scripts.sweep.schema import (
    KEY_COLUMNS,
    SUMMARY_COLUMNS,
    TIMING_COLUMNS,
    VERDICT_COLUMNS,
    columns,
    episode_key,
    setting_columns,
)
from scripts.sweep.stats import group_stats
from scripts.sweep.store import ResultsFile

__all__ = [
    "BACKENDS", "KEY_COLUMNS", "MAX_EPISODES", "SUMMARY_COLUMNS", "TIMING_COLUMNS",
    "VERDICT_COLUMNS", "Plan", "ResultsFile", "SweepOutcome", "Task", "columns", "episode_dir",
    "episode_key", "failed_row", "group_stats", "make_plan", "parse_assignments",
    "parse_seeds", "run_one", "run_sweep", "setting_columns",
]
