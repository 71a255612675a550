"""Run a plan into a directory: resume from ``results.csv`` (skip ``ok`` episodes, retry
failed ones), run the rest on a backend, append each row as it finishes, then rewrite the
file in plan order and write the report (:mod:`scripts.sweep.report`)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from scripts.checks import UsageError
from scripts.sweep import backends
from scripts.sweep.plan import Plan
from scripts.sweep.report import write_report
from scripts.sweep.schema import columns, episode_key
from scripts.sweep.store import ResultsFile, exclusive, sort_key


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
    if backend not in backends.BACKENDS:
        raise UsageError(f"unknown backend {backend!r}; known: {', '.join(backends.BACKENDS)}")
    if backend == "ray":
        backends.import_ray()  # fail before touching the output directory
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with exclusive(out / ".sweep.lock"):
        return _sweep(plan, out, workers, backend, address, progress, command)


class _Progress:
    """Each finished row: appended to results.csv, counted, shown on the progress bar."""

    def __init__(self, res: ResultsFile, plan: Plan, skipped: int, show: bool):
        from tqdm import tqdm

        self.res, self.failed = res, 0
        self.bar = tqdm(total=len(plan.tasks), initial=skipped, unit="ep",
                        desc=f"sweep {plan.scenario_name}", file=sys.stderr, disable=not show,
                        dynamic_ncols=True)

    def __call__(self, row: dict) -> None:
        self.res.append(row)
        self.failed += row["status"] != "ok"
        self.bar.update(1)
        if self.failed:
            self.bar.set_postfix(failed=self.failed)

    def close(self) -> None:
        self.bar.close()
        self.res.close()


def _resume(res: ResultsFile, plan: Plan) -> tuple[list[dict], list]:
    """Compact results.csv (dropping a torn last line and this plan's failed rows, which are
    retried): the rows kept and the plan's tasks still to run."""
    existing = res.load()
    done = {episode_key(r) for r in existing if r["status"] == "ok"}
    keys = {t.key for t in plan.tasks}
    keep = [r for r in existing if r["status"] == "ok" or episode_key(r) not in keys]
    res.rewrite(sorted(keep, key=sort_key(plan)))
    return keep, [t for t in plan.tasks if t.key not in done]


def _sweep(plan, out, workers, backend, address, progress, command) -> SweepOutcome:
    res = ResultsFile(out / "results.csv", columns(kind=plan.kind))
    keep, todo = _resume(res, plan)
    skipped = len(plan.tasks) - len(todo)
    if skipped and progress:
        print(f"rhsim sweep: {skipped} of {len(plan.tasks)} episodes already in {res.path}; "
              f"running {len(todo)}", file=sys.stderr)
    on_row = _Progress(res, plan, skipped, progress)
    try:
        if todo:
            backends.run_tasks(backend, todo, min(workers, len(todo)), on_row, address)
    except KeyboardInterrupt:
        on_row.close()
        n = sum(1 for _ in res.load()) - len(keep)
        print(f"rhsim sweep: interrupted after {n} of {len(todo)} episodes; the finished ones "
              f"are in {res.path}; run the same command again to resume", file=sys.stderr)
        raise
    finally:
        on_row.close()
    rows = res.load()
    res.rewrite(sorted(rows, key=sort_key(plan)))
    keys = {t.key for t in plan.tasks}
    mine = sorted((r for r in rows if episode_key(r) in keys), key=sort_key(plan))
    files = write_report(plan, mine, out, command=command, others=len(rows) - len(mine))
    return SweepOutcome(out, len(plan.tasks), len(todo), skipped, on_row.failed, mine,
                        [res.path, *files])
