"""``rhsim check SPEC TRACE.csv``: the robustness of an STL formula over a recorded trace
(offline monitoring, as rtamt users do it; issue 20).

The trace is a CSV file whose header names the signals (``gap, v, vl, u, ...``: a run's
``trajectory.csv`` works as it is), one row per step; a ``time`` column (or the one named by
``--time-column``), when present, gives each row's time and lets ``--at`` name a time instead
of a step. The semantics are :func:`synth.robustness`'s, exactly: the discrete-time robust
semantics with intervals in steps (Sec. 2 of the paper), ``rho(phi, t)`` reading the rows
``t .. t + horizon(phi)``. ``--subformulas`` also prints every subformula's robustness at the
same step, where its window fits in the trace.

Exit status: 0 when ``rho >= 0`` (satisfied), 1 when ``rho < 0`` (violated), 2 for bad input
(a malformed formula, an unknown signal, a ragged row, a cell that is not a number, a step or
time outside the trace), one line naming the file, line or column at fault.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from scripts.checks import UsageError

MAX_CELL = 64  # characters of one number: longer cells are refused before they are parsed


def register(sub) -> None:
    p = sub.add_parser(
        "check", help="the robustness of an STL formula over a CSV trace (offline monitoring)",
        description="Evaluate an STL formula over a recorded trace: a CSV file whose header "
        "names the signals (a run's trajectory.csv works as it is). Prints rho(phi, t) with "
        "the semantics of synth.robustness. Exit 0: satisfied (rho >= 0); 1: violated; 2: "
        "bad input.")
    p.add_argument("spec", metavar="SPEC", help="STL formula text, e.g. 'G[0,10](gap >= 5)'")
    p.add_argument("trace", metavar="TRACE.csv", help="CSV file: a header of signal names, "
                   "one row per step")
    p.add_argument("--at", metavar="T", default=None,
                   help="evaluate at this time (with a time column) or step (without one); "
                   "default: the first row")
    p.add_argument("--time-column", default="time", metavar="NAME",
                   help="the column holding each row's time, if present (default: time)")
    p.add_argument("--subformulas", action="store_true",
                   help="also print each subformula's robustness at the same step")
    p.add_argument("--signal", action="append", default=[], metavar="NAME=COLUMN",
                   help="read the formula's signal NAME from the column COLUMN (repeatable), "
                   "e.g. --signal a=u --signal al=w on a run's trajectory.csv")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_check)


def read_csv(path: str | Path) -> tuple[list[str], list[list[str]]]:
    """The CSV file's header (each column named once) and its data rows (each as long as
    the header; blank lines dropped), read once."""
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such file (expected a CSV trace with a header row)")
    with path.open(newline="", encoding="utf-8") as fh:
        try:
            rows = [r for r in csv.reader(fh) if r]  # blank lines carry nothing
        except (csv.Error, UnicodeDecodeError) as exc:
            raise UsageError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise UsageError(f"{path}: empty (expected a header row of signal names)")
    header = [h.strip() for h in rows[0]]
    if not all(header) or len(set(header)) != len(header):
        raise UsageError(f"{path}: line 1: the header must name each column once, got "
                         f"{', '.join(map(repr, header))}")
    if not rows[1:]:
        raise UsageError(f"{path}: no rows after the header")
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise UsageError(f"{path}: line {line}: {len(row)} cells, the header has "
                             f"{len(header)} (a ragged row)")
    return header, rows[1:]


def columns(path: str | Path, header: list[str], rows: list[list[str]],
            names) -> dict[str, list[float]]:
    """The columns ``names`` as float lists (the others, such as a run's ``verdict``, may
    hold any text); every cell read must be a number (``inf`` allowed, NaN not)."""
    return {h: [_number(row[j], Path(path), line, h) for line, row in enumerate(rows, 2)]
            for j, h in enumerate(header) if h in names}


def _number(cell: str, path: Path, line: int, name: str) -> float:
    text = cell.strip()
    if len(text) > MAX_CELL:
        raise UsageError(f"{path}: line {line}, column {name!r}: a cell of {len(text)} "
                         f"characters is not a number (at most {MAX_CELL})")
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if math.isnan(value):
        raise UsageError(f"{path}: line {line}, column {name!r}: {text!r} is not a number")
    return value


def _step(at: str | None, n: int, times: list[float] | None,
          time_column: str) -> tuple[int, float]:
    """The row index ``--at`` names, and its time (the index itself without a time column);
    ``n`` rows."""
    if at is None:
        return 0, times[0] if times else 0.0
    try:
        value = float(at)
    except ValueError:
        raise UsageError(f"--at {at!r}: expected a number (a time, or a step)") from None
    if times is None:
        if value != int(value) or not 0 <= value < n:
            raise UsageError(f"--at {at}: without a {time_column!r} column --at is a step, "
                             f"an integer in 0..{n - 1}")
        return int(value), float(int(value))
    hits = [k for k, t in enumerate(times) if math.isclose(t, value, rel_tol=1e-12,
                                                            abs_tol=1e-9)]
    if not hits:
        near = min(range(n), key=lambda k: abs(times[k] - value))
        raise UsageError(f"--at {at}: no row at that time in the {time_column!r} column "
                         f"(nearest: {times[near]:g} at row {near})")
    return hits[0], times[hits[0]]


def _aliases(items: list[str]) -> dict[str, str]:
    """``--signal NAME=COLUMN`` items as ``{NAME: COLUMN}``, each name once."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, col = (part.strip() for part in item.partition("="))
        if not sep or not name or not col:
            raise UsageError(f"--signal {item!r}: expected NAME=COLUMN, e.g. --signal a=u")
        if name in out:
            raise UsageError(f"--signal {name}=...: given twice")
        out[name] = col
    return out


def _subformulas(phi):
    """``phi`` and every subformula below it, each once, outermost first."""
    seen, out, todo = set(), [], [phi]
    while todo:
        f = todo.pop(0)
        if id(f) in seen:
            continue
        seen.add(id(f))
        out.append(f)
        todo.extend(f.children())
    return out


def cmd_check(args) -> int:
    from synth import horizon, parse, robustness
    from synth.printer import to_text
    from synth.stl import signals

    phi = parse(args.spec)
    alias = _aliases(args.signal)
    header, rows = read_csv(args.trace)
    read = set(signals(phi))
    unused = sorted(set(alias) - read)
    if unused:
        raise UsageError(f"--signal {unused[0]}=...: the formula reads no signal "
                         f"{unused[0]!r}; it reads {', '.join(sorted(read)) or 'none'}")
    col_of = {name: alias.get(name, name) for name in read}
    unknown = sorted(c for c in set(col_of.values()) if c not in header)
    if unknown:
        raise UsageError(f"{args.trace}: the formula reads {', '.join(map(repr, unknown))}, "
                         f"not a column of the trace; its columns: {', '.join(header)}"
                         + ("" if alias else " (--signal NAME=COLUMN reads a signal from a "
                            "column of another name)"))
    cols = columns(args.trace, header, rows, set(col_of.values()) | {args.time_column})
    n = len(rows)
    k, time = _step(args.at, n, cols.get(args.time_column), args.time_column)
    trace = {name: cols[col] for name, col in col_of.items()}
    rho = robustness(phi, trace, k) if trace else robustness(phi, {"_": [0.0] * n}, k)
    subs = []
    if args.subformulas:
        for f in _subformulas(phi):
            fits = k + horizon(f) < n
            sub = {name: v for name, v in trace.items() if name in signals(f)} or \
                {"_": [0.0] * n}
            subs.append({"formula": to_text(f),
                         "robustness": robustness(f, sub, k) if fits else None})
    if args.json:
        print(json.dumps({"spec": to_text(phi), "trace": str(args.trace), "step": k,
                          "time": time, "robustness": rho, "satisfied": rho >= 0,
                          "subformulas": subs if args.subformulas else None}))
    else:
        verdict = "satisfied" if rho >= 0 else "VIOLATED"
        print(f"rho({to_text(phi)}, step {k}, time {time:g}) = {rho:.6g}  ({verdict})")
        for s in subs:
            val = "n/a (window past the trace)" if s["robustness"] is None else \
                f"{s['robustness']:.6g}"
            print(f"  {val:>12}  {s['formula']}")
    return 0 if rho >= 0 else 1
