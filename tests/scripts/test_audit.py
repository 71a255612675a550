"""``rhsim audit``: every certified step of a recorded run re-verifies from the files alone,
and a tampered run fails.

Oracle: the audit rebuilds each window from the scenario config and the recorded numbers and
checks the plan with synth.exact.verify, which shares no code with the search that produced
it; tampering with one number must be caught.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from scripts.audit import audit_run
from scripts.cli import main

FAST = ["--steps", "12", "--horizon", "5"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("audit") / "follow-3"
    assert main(["run", "follow", *FAST, "--seed", "3", "--adversary", "hard-brake",
                 "--set", "adversary_start=2", "--set", "gap0=12", "--out", str(out)]) == 0
    return out


def _copy(run_dir: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(run_dir, dst)
    return dst


def test_a_recorded_run_passes_its_audit(run_dir, capsys):
    report = audit_run(run_dir)
    assert report.ok, report.failures
    assert sum(report.passed.values()) == 12  # every step was certified and re-verified
    assert main(["audit", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "PASSED" in out and "dominant: 12 re-verified, 0 failed" in out


def test_one_changed_applied_input_fails_the_audit(run_dir, tmp_path, capsys):
    d = _copy(run_dir, tmp_path)
    path = d / "trajectory.csv"
    rows = list(csv.reader(path.open(newline="")))
    rows[4][5] = repr(float(rows[4][5]) + 1e-9)  # step 3's applied input, off by 1e-9
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    report = audit_run(d)
    assert not report.ok and report.failed["dominant"] == 1
    assert "step 3" in report.failures[0] and "applied input" in report.failures[0]
    assert main(["audit", str(d)]) == 1
    assert "FAILED" in capsys.readouterr().out


def test_a_plan_that_does_not_win_fails_the_audit(run_dir, tmp_path):
    # replace step 5's plan by full throttle (first input kept, so only the proof can catch it)
    d = _copy(run_dir, tmp_path)
    path = d / "certificates.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[5])
    controls = rec["certificate"]["controls"]
    for t in range(1, 5):
        controls[t] = ["3"]
    lines[5] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    report = audit_run(d)
    assert report.failed["dominant"] == 1
    assert "refutes" in report.failures[0]


def test_a_moved_window_fails_the_audit(run_dir, tmp_path):
    d = _copy(run_dir, tmp_path)
    path = d / "certificates.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[2])
    rec["certificate"]["x_start"][0] += 10.0  # a more comfortable gap than the real one
    lines[2] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    report = audit_run(d)
    assert report.failed["dominant"] == 1 and "starts at" in report.failures[0]


def test_fallback_steps_are_counted_uncertified(tmp_path):
    # an infeasible start (gap 6 m at 30 m/s behind a stopped lead): nothing to certify
    out = tmp_path / "r"
    assert main(["run", "follow", "--steps", "3", "--horizon", "5", "--set", "gap0=6",
                 "--set", "ego_speed0=30", "--set", "lead_speed0=0", "--out", str(out)]) == 0
    report = audit_run(out)
    assert report.ok and report.uncertified["fallback"] >= 1


def test_unreadable_run_dirs_exit_2(tmp_path, capsys):
    assert main(["audit", str(tmp_path / "nope")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["audit", str(tmp_path / "empty")]) == 2
    assert "certificates.jsonl" in capsys.readouterr().err


def test_hard_brake_to_a_stop_has_no_vacuous_certificate():
    # The run: a lead braking to a stop (seed 3); every window from step 49 on used to
    # be vacuous (the inferred past made the assumption false). Now each certified step's
    # assumption is shown satisfiable and the run passes its audit (the conftest audits it).
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    sc = get_scenario("follow").with_settings({"steps": "60", "horizon": "5", "budget": "10"})
    res = run_episode(sc, 3, adversary="hard-brake")
    assert res.states[-1, 2] < 1e-9  # the lead has stopped
    certs = [r.certificate for r in res.records]
    assert all(c is not None for c in certs), [r.tiers for r in res.records if not r.certificate]
    assert all(c.assumption_satisfiable for c in certs)
    assert res.summary()["reproducible"]


def test_a_binding_wall_clock_guard_is_reported_as_not_reproducible(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "follow", "--steps", "3", "--horizon", "5", "--set", "budget=0.0001",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reproducible"] is False
    assert "wall-clock guard" in summary["reproducibility"]
    assert "WARNING" in capsys.readouterr().out
