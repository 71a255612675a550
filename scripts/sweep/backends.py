"""Where a sweep's episodes run: ``process`` (a local process pool, or in-process with one
worker) and ``ray``. Each backend calls ``on_row`` with every episode's row as it finishes;
a dead worker or a lost result becomes a failed row, never a lost episode.

``process`` is a :class:`concurrent.futures.ProcessPoolExecutor` with the ``forkserver``
start method, the server preloading :mod:`scenarios.episode` so workers start without
re-importing highway-env (``fork`` from a process that has used Z3 is unsafe; see
BENCHMARKS.md for measured start-up costs). ``ray`` connects to ``address`` or starts a local
Ray with ``num_cpus=workers`` and shuts it down at the end.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from scripts.checks import UsageError
from scripts.sweep.episode import failed_row, run_one
from scripts.sweep.plan import Task

BACKENDS = ("process", "ray")
START_METHOD = "forkserver"
PRELOAD = ["scenarios.episode"]

OnRow = Callable[[dict], None]


def run_tasks(backend: str, tasks: list[Task], workers: int, on_row: OnRow,
              address: str | None = None) -> None:
    """Run ``tasks`` on ``backend`` (one of :data:`BACKENDS`)."""
    if backend == "ray":
        run_ray(tasks, workers, on_row, address)
    else:
        run_process(tasks, workers, on_row)


def run_process(tasks: list[Task], workers: int, on_row: OnRow) -> None:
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


def run_ray(tasks: list[Task], workers: int, on_row: OnRow, address: str | None = None) -> None:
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
