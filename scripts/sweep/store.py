"""``results.csv`` and its lock: rows read back (a torn or corrupted row dropped), appended
and flushed as episodes finish, rewritten atomically in plan order; one sweep per directory."""

from __future__ import annotations

import contextlib
import csv
import io
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from scripts.checks import MAX_SEED, UsageError
from scripts.sweep.plan import Plan
from scripts.sweep.schema import (
    NULLABLE_COLUMNS,
    episode_key,
    kind_of,
    summary_columns,
    typed_columns,
)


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
    kind = kind_of(row)
    bools, ints = typed_columns(kind)
    try:
        if not 0 <= int(row["seed"]) <= MAX_SEED:
            return False
        for c in summary_columns(kind):
            v = row[c]
            if v == "" and c in NULLABLE_COLUMNS:
                continue
            if c in bools:
                if v not in ("True", "False"):
                    return False
            elif c in ints:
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


@contextlib.contextmanager
def exclusive(path: Path):
    """Hold an ``flock`` on ``path`` (released by the OS even if the holder is killed); a
    second sweep into the same directory is refused while the first holds it."""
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
