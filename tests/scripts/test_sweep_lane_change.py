"""``rhsim sweep lane-change``: seeds x adversaries x controllers (the loop and the IDM+MOBIL
baseline), each row what a direct :func:`scenarios.lanechange.run_lane_change` of the same
(config, seed) gives; groups.csv the sums of the rows; resume; bad input; and a car-following
sweep's columns unchanged (its results.csv still resumes). Episodes are 2 steps long."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from scenarios.lanechange import load_lane_change, run_lane_change
from scripts import sweep
from scripts.cli import main

#: The header of a car-following results.csv before the lane change was swept (a sweep
#: refuses to resume a file with other columns).
GAP_COLUMNS = (
    "scenario,seed,adversary,controller,steps,policy_frequency,simulation_frequency,gap0,"
    "ego_speed0,lead_speed0,a_min,a_max,al_min,al_max,d_safe,d_max,vl_min,vl_max,"
    "assume_margin,v_max,v_target,v_cap,terminal_margin,terminal_set,horizon,eps,budget,"
    "max_calls,method,reactive,reactive_depth,adversary_start,cut_in_time,cut_in_offset,"
    "cut_in_window,plant,guarantee,assume,objective,status,error,trajectory,collided,min_gap,"
    "robustness,satisfied,steps_run,feasible_start,latency_median_ms,latency_p95_ms,"
    "latency_max_ms,verdict_dominant,verdict_reactive,verdict_shifted,verdict_fallback,"
    "verdict_idm,verdict_user,certified_steps,reproducible,clock_bound_steps,oracle_calls,"
    "final_speed,mean_speed,wall_s").split(",")


def read(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def lc_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("lcsweep") / "out"
    argv = ["sweep", "lane-change", "--seeds", "0:2", "--adversary", "gap-closer,hard-brake",
            "--controller", "rhc,idm", "--steps", "2", "--workers", "1", "--out", str(out),
            "--quiet", "--keep-trajectories"]
    assert main(argv) == 0
    return out, argv


def test_rows_are_the_direct_runs(lc_sweep):
    out, _ = lc_sweep
    rows = read(out / "results.csv")
    assert len(rows) == 2 * 2 * 2 and all(r["status"] == "ok" for r in rows)
    assert {(r["seed"], r["adversary"], r["controller"]) for r in rows} == {
        (s, a, c) for s in "01" for a in ("gap-closer", "hard-brake") for c in ("rhc", "idm")}
    sc = load_lane_change().with_settings({"steps": "2"})
    for r in rows:
        res = run_lane_change(sc, int(r["seed"]), controller=r["controller"],
                              adversary=r["adversary"])
        s = res.summary()
        assert r["steps"] == "2" and r["steps_run"] == str(res.steps)
        assert r["robustness"] == repr(s["robustness"])
        assert r["satisfied"] == str(s["satisfied"]) and r["collided"] == str(res.collided)
        assert r["lane_changed"] == str(s["lane_changed"])
        assert r["lane_change_time"] == ("" if s["lane_change_time"] is None
                                         else repr(s["lane_change_time"]))
        # verdicts from the direct run's per-step verdict list (not its summary)
        for v in sweep.VERDICT_COLUMNS:
            assert int(r[f"verdict_{v}"]) == res.verdicts.count(v), (r, v)
        certified = sum(rec.certificate is not None for rec in res.records)
        assert int(r["certified_steps"]) == certified
        assert certified == (res.steps if r["controller"] == "rhc" else 0) or \
            int(r["verdict_fallback"]) > 0
        assert int(r["assumption_broken_steps"]) == sum(rec.assumption_held is False
                                                        for rec in res.records)
        # violations: phi's running minimum is negative exactly when some state violates it
        assert (int(r["violation_steps"]) > 0) == (min(res.robustness_so_far) < 0)
        assert float(r["min_gap"]) == float(min(res.states[:, 0]))  # the ego stays in lane 0
        assert r["final_lane"] == str(sc.lane_of(res.states[-1, 3]))


def test_groups_and_report_sum_the_rows(lc_sweep):
    out, _ = lc_sweep
    rows, groups = read(out / "results.csv"), read(out / "groups.csv")
    assert len(groups) == 4
    for g in groups:
        mine = [r for r in rows if (r["controller"], r["adversary"]) ==
                (g["controller"], g["adversary"])]
        assert int(g["episodes"]) == len(mine) == 2
        for gcol, rcol in (("steps", "steps_run"), ("certified_steps", "certified_steps"),
                           ("steps_fallback", "verdict_fallback"),
                           ("violation_steps", "violation_steps"),
                           ("assumption_broken_steps", "assumption_broken_steps")):
            assert int(g[gcol]) == sum(int(r[rcol]) for r in mine), gcol
        assert int(g["lane_changed"]) == sum(r["lane_changed"] == "True" for r in mine)
        assert int(g["collisions"]) == sum(r["collided"] == "True" for r in mine)
        assert int(g["violations"]) == sum(int(r["violation_steps"]) > 0 for r in mine)
    report = (out / "report.md").read_text()
    assert "### The lane change" in report and "rhsim sweep lane-change" in report
    assert "rhc vs gap-closer" in report and "idm vs hard-brake" in report
    assert (out / "outcome.png").read_bytes()[:4] == b"\x89PNG"


def test_rerun_skips_every_episode(lc_sweep, capsys):
    out, argv = lc_sweep
    before = read(out / "results.csv")
    assert main(argv) == 0
    assert "8 episodes: 0 run, 8 already done" in capsys.readouterr().out
    assert read(out / "results.csv") == before  # empty lane_change_time cells are valid


@pytest.mark.parametrize("extra, needle", [
    (["--controller", "rhc,mine.py:Ctrl"], "known: rhc, idm"),
    (["--adversary", "cut-in"], "known adversaries: gap-closer"),
    (["--grid", "nope=1,2"], "unknown lane-change setting 'nope'"),
    (["--set", "dv=-1"], "dv must be > 0"),
    (["--user-timeout", "3"], "takes no user code"),
])
def test_bad_input_exit_2(tmp_path, capsys, extra, needle):
    argv = ["sweep", "lane-change", "--seeds", "0", "--steps", "2", "--workers", "1",
            "--out", str(tmp_path / "o"), "--quiet", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_car_following_columns_unchanged_and_kinds_not_mixed(lc_sweep, capsys):
    assert sweep.columns() == GAP_COLUMNS
    out, _ = lc_sweep
    argv = ["sweep", "follow", "--seeds", "0", "--controller", "idm", "--steps", "2",
            "--workers", "1", "--out", str(out), "--quiet"]
    assert main(argv) == 2  # a lane-change results.csv is not a follow sweep's
    assert "holds another sweep" in capsys.readouterr().err


def test_kept_episodes_audit_and_a_corrupted_row_is_rerun(lc_sweep, tmp_path, capsys):
    """A kept rhc episode passes `rhsim audit` and its summary is the row's; a copy of the
    sweep with one row's cell corrupted re-runs that episode only."""
    import json
    import shutil

    from scripts.audit import audit_run

    out, argv = lc_sweep
    rows = read(out / "results.csv")
    r = next(r for r in rows if r["controller"] == "rhc" and r["adversary"] == "hard-brake")
    report = audit_run(r["trajectory"])
    assert report.ok, report.lines()
    s = json.loads((Path(r["trajectory"]) / "summary.json").read_text())
    assert r["robustness"] == repr(s["robustness"]) and r["certified_steps"] == \
        str(s["certified_steps"])
    copy = tmp_path / "copy"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("episodes", ".sweep.lock"))
    text = (copy / "results.csv").read_text().splitlines()
    header = text[0].split(",")
    cells = text[1].split(",")
    cells[header.index("violation_steps")] = "x"
    (copy / "results.csv").write_text("\n".join([text[0], ",".join(cells), *text[2:]]) + "\n")
    again = [a for a in argv if a != "--keep-trajectories"]
    again[again.index("--out") + 1] = str(copy)
    assert main(again) == 0
    assert "8 episodes: 1 run, 7 already done" in capsys.readouterr().out
    assert read(copy / "results.csv")[0]["violation_steps"] == rows[0]["violation_steps"]
