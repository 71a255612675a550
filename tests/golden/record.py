"""Record the closed-loop trajectories the behaviour test compares against.

Run ``python -m tests.golden.record`` to rewrite ``tests/golden/*.csv`` -- only when a change
is *meant* to alter what the controller does (say so in the commit message). The runs use a
wall-clock budget far above what any step needs, so every step is decided by its oracle-call
budget and the trajectory is the same on any machine.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from scenarios.episode import run_episode
from scenarios.library import get_scenario

HERE = Path(__file__).parent
# (scenario, adversary, seed, steps, controller, settings): every bundled scenario, several
# adversaries, and settings that reach every tier (solve_affine, shifted, fallback)
CASES = [
    ("follow", "worst-case", 0, 30, "rhc", {}),
    ("follow", "hard-brake", 1, 40, "rhc", {}),
    ("follow", "random", 2, 25, "rhc", {}),
    ("follow", "hard-brake", 0, 40, "idm", {}),
    ("follow", "worst-case", 0, 15, "rhc", {"gap0": "6", "ego_speed0": "30"}),
    ("follow", "hard-brake", 0, 20, "rhc", {"method": "memoryless"}),
    ("follow", "hard-brake", 0, 30, "rhc", {"max_calls": "2", "plant": "model"}),
    ("stop-and-go", "stop-and-go", 0, 40, "rhc", {}),
    ("cut-in", "hard-brake", 0, 40, "rhc", {}),
    ("platoon", "worst-case", 0, 20, "rhc", {}),
    ("platoon", "random", 1, 20, "rhc", {}),
    ("platoon", "worst-case", 0, 10, "rhc", {"reactive": "false"}),
    ("platoon", "hard-brake", 1, 8, "rhc", {"gap0": "9.5", "ego_speed0": "21"}),
]
# every trajectory column but the machine-dependent one
COLUMNS = ("k", "time", "gap", "v", "vl", "u", "w", "verdict", "oracle_calls",
           "robustness_so_far")


def case_id(case) -> str:
    name, adversary, seed, steps, controller, settings = case
    extra = "".join(f"-{k}={v}" for k, v in sorted(settings.items()))
    return f"{name}-{adversary}-{seed}-{steps}-{controller}{extra}"


def run_case(case) -> str:
    """The trajectory of one case as CSV text (floats by ``repr``: the exact numbers)."""
    name, adversary, seed, steps, controller, settings = case
    sc = get_scenario(name).with_settings({"steps": str(steps), "budget": "60", **settings})
    res = run_episode(sc, seed, controller=controller, adversary=adversary)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(COLUMNS)
    for row in res.rows():
        k, t, g, v, vl, u, w, verdict, _latency, calls, rho = row
        wr.writerow([k, repr(float(t)), repr(float(g)), repr(float(v)), repr(float(vl)),
                     repr(float(u)), repr(float(w)), str(verdict), int(calls),
                     repr(float(rho))])
    return buf.getvalue()


def main() -> None:
    for case in CASES:
        (HERE / f"{case_id(case)}.csv").write_text(run_case(case))
        print("wrote", case_id(case))


if __name__ == "__main__":
    main()
