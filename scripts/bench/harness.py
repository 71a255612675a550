"""BENCHMARKS.md: each benchmark script owns one ``## `` section and rewrites only that one."""

from __future__ import annotations

import re
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "BENCHMARKS.md"
HEADER = (
    "# Benchmarks\n\n"
    "Figures come from the benchmark scripts named in each section (`python -m scripts.bench_*`,\n"
    "e.g. `python -m scripts.bench_robustness`); rerun a script to refresh its section.\n"
)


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


def machine() -> str:
    """The machine a figure was measured on: cores and CPU, and the versions that matter."""
    import os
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
