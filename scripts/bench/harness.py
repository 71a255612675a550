"""The benchmarks' one harness: markdown tables, timing, the machine and the commit a figure
was measured on, the BENCHMARKS.md section writer, and the command line every benchmark
shares (``--no-write``). Each benchmark module of :mod:`scripts.bench` owns one ``## ``
section of BENCHMARKS.md and rewrites only that one; no benchmark imports another."""

from __future__ import annotations

import argparse
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "BENCHMARKS.md"
HEADER = (
    "# Benchmarks\n\n"
    "Figures come from the benchmark scripts named in each section (`python -m scripts.bench.*`,\n"
    "e.g. `python -m scripts.bench.robustness`); rerun a script to refresh its section.\n"
)


# ============================================================================ tables


def table(head: Sequence[str], rows: Iterable[Sequence], align: str | None = None) -> str:
    """A markdown table: the header cells, one row of cells per item of ``rows`` (each cell
    formatted by ``str``), and ``align`` one letter per column, ``l`` (``---``) or ``r``
    (``---:``; default: every column ``l``)."""
    align = align or "l" * len(head)
    if len(align) != len(head):
        raise ValueError(f"align {align!r} has {len(align)} letters for {len(head)} columns")
    sep = {"l": "---", "r": "---:"}
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(sep[a] for a in align) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


# ============================================================================ timing


def timed(fn: Callable, *args, **kwargs) -> tuple[object, float]:
    """``fn(*args, **kwargs)`` and its wall-clock seconds."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def best_of(fn: Callable[[], object], repeat: int) -> float:
    """The least wall-clock seconds of ``repeat`` calls of ``fn()``."""
    return min(timed(fn)[1] for _ in range(repeat))


def load_average() -> str:
    """The load average over 1 / 5 / 15 min ("?" where the OS has none)."""
    if not hasattr(os, "getloadavg"):
        return "?"
    return " / ".join(f"{x:.1f}" for x in os.getloadavg())


# ============================================================================ provenance


def machine() -> str:
    """The machine a figure was measured on: cores and CPU, and the versions that matter."""
    import platform

    import numpy as np
    import z3

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
            f"z3 {z3.get_version_string()}, numpy {np.__version__}, "
            f"{platform.system()} {platform.release()}")


def code_version() -> str:
    """The commit benchmarked, and whether the code it runs had uncommitted changes."""
    import subprocess

    root = BENCHMARKS.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                              capture_output=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "synth", "mpc",
                                "scenarios"], cwd=root, text=True, capture_output=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown commit"
    return f"commit {head}" + (" with uncommitted changes in synth/mpc/scenarios" if dirty
                               else "")


# ============================================================================ BENCHMARKS.md


def write_section(section: str, text: str, path: Path = BENCHMARKS) -> None:
    """Replace the section headed ``section`` (a ``## ...`` line) with ``text``, which starts
    with that heading, or append it; the file's other sections are left as they are."""
    old = path.read_text() if path.exists() else HEADER
    pattern = re.compile(rf"^{re.escape(section)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(old):
        new = pattern.sub(lambda _: text.rstrip("\n") + "\n\n", old, count=1)
    else:
        new = old.rstrip("\n") + "\n\n" + text
    path.write_text(new.rstrip("\n") + "\n")


def publish(section: str, text: str, args: argparse.Namespace) -> None:
    """Print a benchmark's section and, unless ``--no-write``, write it into BENCHMARKS.md."""
    print()
    print(text)
    if not args.no_write:
        write_section(section, text)
        print(f"wrote section {section!r} of {BENCHMARKS}")


# ============================================================================ command line


def parser(module: str, doc: str | None) -> argparse.ArgumentParser:
    """A benchmark's command line (``python -m scripts.bench.MODULE``): its docstring as the
    help text, and ``--no-write`` (print the section, leave BENCHMARKS.md alone)."""
    ap = argparse.ArgumentParser(prog=f"python -m scripts.bench.{module}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-write", action="store_true", help="do not update BENCHMARKS.md")
    return ap
