"""Does a solve's budget bound large formulas? Wall time of ``synth.solve(timeout_s=T)`` and of
``rhsim solve --timeout T`` against T (:mod:`synth.clock`: the encodings check the deadline).

Run ``python -m scripts.bench.clock`` (``--timeout T``, default 2 s; ``--sizes 1000,5000,10000``
characters; ``--no-write`` to leave BENCHMARKS.md alone). Formulas: conjunctions
``G[1,10](gap + i*v >= i mod 7) & ...`` of the given length over the car-following game at
H = 10 (each conjunct a new predicate: 10 instances each, nothing shared). ``synth.solve`` is
timed in-process after the problem is built (parsing is outside its budget);
``rhsim solve`` as a command in a fresh interpreter (reading and parsing the file are in its
budget; the interpreter's start-up, imports and exit are not, and are reported as the wall
time of ``rhsim --version``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scripts.bench.harness import load_average, machine, parser, publish, table
from scripts.bench.problems import car_following
from synth import solve
from synth.problem import Problem

SECTION = "## Budgets on large formulas (synth.clock)"
GAMES = [("eps-cegis", "dominant"), ("z3-direct", "dominant"), ("memoryless", "dominant"),
         ("eps-cegis", "reactive"),
         ("eps-cegis", "affine")]
ROOT = Path(__file__).resolve().parents[2]
TOML = ROOT / "scenarios" / "games" / "car_following.toml"


def long_formula(chars: int) -> str:
    """A conjunction of distinct ``G[1,10]`` predicates of at most ``chars`` characters."""
    parts, n, i = [], 0, 0
    while True:
        p = f"G[1,10](gap + {i}*v >= {i % 7})"
        if n + len(p) + 3 > chars:
            return " & ".join(parts)
        parts.append(p)
        n, i = n + len(p) + 3, i + 1


def _problem(formula: str) -> Problem:
    base = car_following(10, 30)
    return Problem(system=base.system, x0=base.x0, bounds=base.bounds, formula=formula,
                   horizon=10, eps=0.1)


def _cli(formula: str, timeout: float, folder: Path) -> tuple[str, float]:
    """``rhsim solve FILE --timeout T --json`` in a fresh interpreter: (verdict, wall [s])."""
    text = TOML.read_text().replace(
        'formula = "G[1,10](vl >= 0) -> G[1,10](gap >= 5 & v >= 0 & v <= 40)"',
        f'formula = "{formula}"', 1)
    path = folder / "big.toml"
    path.write_text(text)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "scripts.cli", "solve", str(path), "--timeout",
                          f"{timeout:g}", "--json"], capture_output=True, text=True, check=True,
                         cwd=ROOT)
    return json.loads(out.stdout)["verdict"], time.perf_counter() - t0


def _startup() -> float:
    """The wall time of ``rhsim --version``: the interpreter's start-up, imports and exit."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scripts.cli", "--version"], capture_output=True,
                   check=True, cwd=ROOT)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = parser("clock", __doc__)
    ap.add_argument("--timeout", type=float, default=2.0, help="the budget T [s]")
    ap.add_argument("--sizes", default="1000,5000,10000", help="formula lengths [characters]")
    args = ap.parse_args(argv)
    T = args.timeout
    rows = []
    start = _startup()
    with tempfile.TemporaryDirectory() as tmp:
        for chars in (int(s) for s in args.sizes.split(",")):
            f = long_formula(chars)
            for method, game in GAMES:
                p = _problem(f)  # a fresh problem: nothing cached from the last solve
                t0 = time.perf_counter()
                r = solve(p, method=method, game=game, timeout_s=T)
                wall = time.perf_counter() - t0
                rows.append((len(f), f.count("G[") * 10, f"synth.solve {game} ({method})",
                             r.verdict, f"{wall:.2f}", f"{wall / T:.2f}"))
                print(*rows[-1], sep="  ", flush=True)
            verdict, wall = _cli(f, T, Path(tmp))
            net = wall - start  # without the interpreter's start-up and exit
            rows.append((len(f), f.count("G[") * 10, "rhsim solve (eps-cegis), command", verdict,
                         f"{wall:.2f} ({net:.2f} net)", f"{net / T:.2f} net"))
            print(*rows[-1], sep="  ", flush=True)
    text = "\n".join([
        SECTION, "",
        f"`python -m scripts.bench.clock --timeout {T:g} --sizes {args.sizes}` ({machine()}; "
        f"load average at the end {load_average()}). One run per row, on shared cores. "
        "Before the encodings checked the clock (session 4), a 10,000-character formula of "
        "this shape took 2.3-7 s against a 2 s budget. Wall = the call's own time (see the "
        "module docstring); ratio = wall / budget; verdict \"unknown\" is the timeout "
        f"(stop \"time\"). `rhsim --version` took {start:.2f} s (start-up and exit, "
        "outside the budget): a command's \"net\" time is its wall time less that.", "",
        table(("chars", "instances", "call", "verdict", "wall [s]", "ratio"), rows,
              "rrllrr"), ""])
    publish(SECTION, text, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
