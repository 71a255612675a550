"""The lane-change scenario end to end: the loop certifies a lane change on the default seed,
the gap-closing adversary makes it abort or wait (certified, no collision), the run's files
carry y / lane / lane_changed, and ``rhsim audit`` passes on every run written here (and fails
on a tampered one). Short episodes."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import scenarios  # noqa: F401 -- registers the gym ids
from scenarios.lanechange import LaneChange, load_lane_change, run_lane_change
from scripts.audit import audit_run
from synth.errors import ProblemError


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    sc = load_lane_change().with_settings({"steps": "14"})
    res = run_lane_change(sc, 0)
    out = tmp_path_factory.mktemp("lc") / "run"
    res.write(out)
    return sc, res, out


def test_default_seed_changes_lane_certified(default_run):
    sc, res, out = default_run
    s = res.summary()
    assert s["lane_changed"] and not s["collided"] and s["robustness"] >= 0
    assert s["lane_change_time"] <= sc.change_by
    assert s["verdicts"]["fallback"] == 0 and s["certified_steps"] == res.steps
    # oracle: the ego's body is wholly in lane 1 at the end, by the simulator's own lane index
    assert res.states[-1, 3] >= 2 + float(sc.half_width)


def test_files_carry_lateral_fields_and_audit_passes(default_run):
    sc, res, out = default_run
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert {"y", "lane", "psi", "delta"} <= set(rows[0])
    assert rows[0]["lane"] == "0" and rows[-1]["lane"] == "1"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lane_changed"] is True and summary["kind"] == "lane-change"
    report = audit_run(out)
    assert report.ok, report.lines()
    assert report.passed["dominant"] + report.passed["reactive"] == res.steps


def test_audit_fails_a_transition_outside_the_error_box(default_run, tmp_path):
    sc, res, out = default_run
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in ("summary.json", "certificates.jsonl"):
        (bad / f).write_text((out / f).read_text())
    rows = list(csv.reader((out / "trajectory.csv").open()))
    col = rows[0].index("y")
    rows[5][col] = repr(float(rows[5][col]) + 2 * float(sc.bound().ey))  # beyond the box
    with (bad / "trajectory.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    report = audit_run(bad)
    assert not report.ok and any("ey" in f for f in report.failures), report.lines()


def test_gap_closer_makes_the_loop_abort_or_wait(tmp_path):
    """Car 1 starts 4 m behind (beside the ego) and closes as soon as the ego moves: the loop
    must never overlap lane 1 while car 1 is within L + d_safe -- it waits at lane 0's edge --,
    stays certified and does not collide."""
    sc = load_lane_change().with_settings({"steps": "8", "s1_0": "-4.0"})
    res = run_lane_change(sc, 0, adversary="gap-closer")
    w = float(sc.half_width)
    assert not res.collided and res.robustness >= 0
    assert all(v in ("dominant", "reactive", "shifted") for v in res.verdicts)
    overlap = res.states[:, 3] > 2 - w
    close = np.abs(res.states[:, 5]) < 5 + sc.d_safe
    assert not np.any(overlap & close)
    assert np.any(res.w > 0)  # the adversary did close in: the ego had started to move
    assert res.states[:, 3].max() > 0.5
    assert not res.summary()["lane_changed"]
    res.write(tmp_path / "run")
    assert audit_run(tmp_path / "run").ok


def test_idm_mobil_baseline_runs_and_audits(tmp_path):
    sc = load_lane_change().with_settings({"steps": "6"})
    res = run_lane_change(sc, 0, controller="idm", adversary="random")
    assert res.verdicts == ["idm"] * 6
    res.write(tmp_path / "idm")
    assert audit_run(tmp_path / "idm").ok


def test_bad_settings_are_typed_errors():
    with pytest.raises(ProblemError, match="v1_max"):
        LaneChange(v1_max=30.0)
    with pytest.raises(ProblemError, match="unknown lane-change setting"):
        load_lane_change().with_settings({"nope": "1"})
    with pytest.raises(ProblemError, match="adversary"):
        LaneChange(adversary="nobody")
    for key in ("psi_max", "gap0", "dv"):
        with pytest.raises(ProblemError, match=key):
            LaneChange(**{key: 0.0})
    with pytest.raises(ProblemError, match="finite"):
        LaneChange(d_safe=float("nan"))


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # units: m/s^2, rad
def test_gym_lane_change_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("rhsim/LaneChange-v0", steps=4)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (7,) and env.action_space.shape == (2,)
    obs, r, term, trunc, info = env.step(np.array([0.0, 0.01], np.float32))
    assert info["y"] > 0 and -11 <= r <= 1 and math.isfinite(info["robustness"])


def test_plot_draws_the_top_view(default_run, tmp_path):
    from scripts.plots.lateral import has_lateral
    from scripts.plots.trajectory import plot_trajectory

    sc, res, out = default_run
    assert has_lateral(out / "trajectory.csv")
    png = plot_trajectory(out / "trajectory.csv", res.summary(), tmp_path / "t.png", dpi=50)
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] > 300 and img.std() > 0.05  # a drawn figure, not a blank canvas


def test_cli_runs_lane_change_and_refuses_bad_settings(tmp_path, capsys):
    from scripts.cli.app import main

    assert main(["run", "lane-change", "--steps", "2", "--out", str(tmp_path / "r"),
                 "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["kind"] == "lane-change" and "lane_changed" in got and got["steps"] == 2
    assert {"trajectory.png", "certificates.jsonl"} <= {p.name for p in (tmp_path / "r").iterdir()}
    assert main(["audit", str(tmp_path / "r")]) == 0
    assert main(["run", "lane-change", "--set", "nope=1", "--out", str(tmp_path / "x")]) == 2
    assert "unknown lane-change setting 'nope'" in capsys.readouterr().err


def test_audit_fails_relabelled_and_forged_strategies(default_run, tmp_path):
    """A dominant step relabelled reactive with a forged tree, and a plan claiming depth 0:
    both fail (the tree by the audit's path-by-path reader, the depth by the record)."""
    sc, res, out = default_run
    bad = tmp_path / "forged"
    bad.mkdir()
    recs = [json.loads(line) for line in (out / "certificates.jsonl").read_text().splitlines()]
    recs[2]["verdict"] = "reactive"
    recs[2]["certificate"].update(strategy={"tree": {"bogus": 1}}, depth=1)
    recs[3]["certificate"]["depth"] = 0
    (bad / "certificates.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    rows = list(csv.reader((out / "trajectory.csv").open()))
    rows[3][rows[0].index("verdict")] = "reactive"
    with (bad / "trajectory.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    summary = json.loads((out / "summary.json").read_text())
    summary["verdicts"].update(dominant=summary["verdicts"]["dominant"] - 1, reactive=1)
    (bad / "summary.json").write_text(json.dumps(summary))
    report = audit_run(bad)
    assert report.failed["reactive"] == 1 and report.failed["dominant"] == 1, report.lines()
    assert any("malformed strategy" in f for f in report.failures)
    assert any("a plan has none" in f for f in report.failures)


def _copy_run(out, dest, *, summary=None, records=None):
    dest.mkdir()
    (dest / "trajectory.csv").write_text((out / "trajectory.csv").read_text())
    s = json.loads((out / "summary.json").read_text()) if summary is None else summary
    (dest / "summary.json").write_text(json.dumps(s))
    recs = records if records is not None else \
        [json.loads(line) for line in (out / "certificates.jsonl").read_text().splitlines()]
    (dest / "certificates.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return dest


def test_assumption_held_and_broken_steps_are_audited(default_run, tmp_path):
    """Issue 19 for the lane change: every certified step of the honest run says
    assumption_held true (car 1 stays in its speed range) and summary.json lists no broken
    step; flipping a record's flag, or listing a step in summary.json, fails the audit."""
    sc, res, out = default_run
    recs = [json.loads(line) for line in (out / "certificates.jsonl").read_text().splitlines()]
    assert all(r["assumption_held"] is True for r in recs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["assumption_broken_steps"] == []
    report = audit_run(out)
    assert report.ok and not report.coverage, report.lines()
    assert any("ball of radius" in c for c in report.checked)

    recs[4]["assumption_held"] = False
    flipped = _copy_run(out, tmp_path / "flipped", records=recs,
                        summary={**summary, "assumption_broken_steps": [4]})
    report = audit_run(flipped)
    assert not report.ok and report.failed["dominant"] + report.failed["reactive"] == 1
    assert any("step 4" in f and "assumption_held False" in f for f in report.failures), \
        report.lines()
    listed = _copy_run(out, tmp_path / "listed", summary={**summary,
                                                          "assumption_broken_steps": [2]})
    report = audit_run(listed)
    assert any("assumption_broken_steps" in f for f in report.failures), report.lines()


def test_a_car_leaving_its_speed_range_is_not_covered(monkeypatch, tmp_path):
    """Car 1 brakes fully from v1_min (24 m/s): after step 0 it is below its assumed range,
    so step 0's certificate does not cover what happened. The run says so (the record's
    assumption_held false, summary.json's assumption_broken_steps), the audit passes with
    NOT COVERED lines, and the record's flag set back to true is caught."""
    import scenarios.lanechange as lc

    sc = load_lane_change().with_settings({"steps": "2", "v1_0": "24"})
    monkeypatch.setattr(lc, "make_car1_adversary", lambda sc, name, seed: lambda k, x, p: -3.0)
    res = run_lane_change(sc, 0)
    assert res.states[1, 6] < sc.v1_min  # the simulator's car 1 left [v1_min, v1_max]
    assert res.records[0].certificate is not None
    s = res.summary()
    assert 0 in s["assumption_broken_steps"]
    out = tmp_path / "run"
    res.write(out)
    report = audit_run(out)
    assert report.ok, report.lines()
    assert any("broke the assumption" in c and "0" in c for c in report.coverage)
    assert any("breaks the assumption" in c for c in report.coverage), report.lines()
    recs = [json.loads(line) for line in (out / "certificates.jsonl").read_text().splitlines()]
    recs[0]["assumption_held"] = True
    s2 = {**s, "assumption_broken_steps": [k for k in s["assumption_broken_steps"] if k]}
    report = audit_run(_copy_run(out, tmp_path / "relabelled", records=recs, summary=s2))
    assert any("step 0" in f and "assumption_held True" in f for f in report.failures), \
        report.lines()
