"""``rhsim run`` and ``rhsim plot``: files written, one JSON object on stdout, offline
re-plotting, helpful exit-2 errors, the IDM baseline, infeasible starts and determinism.

Runs are short (15 steps, H = 5) so the whole file stays well under a minute and a half.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from scripts.cli import main

FAST = ["--steps", "15", "--horizon", "5"]
REQUIRED = ("collided", "min_gap", "robustness", "steps", "step_latency_ms", "verdicts", "out")


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def follow_run(tmp_path_factory) -> Path:
    """One short follow run shared by the read-only checks."""
    out = tmp_path_factory.mktemp("runs") / "follow-0"
    assert main(["run", "follow", *FAST, "--out", str(out)]) == 0
    return out


def test_run_writes_summary_csv_and_png(follow_run):
    for name in ("summary.json", "trajectory.csv", "trajectory.png"):
        assert (follow_run / name).is_file(), name
    summary = json.loads((follow_run / "summary.json").read_text())
    rows = read_rows(follow_run / "trajectory.csv")
    assert summary["steps"] == 15 and len(rows) == 16  # 15 steps + the final state
    assert rows[-1]["u"] == "" and rows[-1]["verdict"] == ""
    assert (follow_run / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_readable_summary_names_outcome_and_files(capsys, tmp_path):
    code, out, _ = run(capsys, "run", "follow", *FAST, "--out", str(tmp_path / "r"))
    assert code == 0
    for word in ("outcome", "min gap", "robustness", "verdicts", "latency", str(tmp_path / "r")):
        assert word in out


def test_json_stdout_is_exactly_one_object(tmp_path):
    """In a subprocess, so anything a library prints on import or while running would show."""
    out_dir = tmp_path / "j"
    env = {k: v for k, v in os.environ.items() if k != "SDL_VIDEODRIVER"}
    proc = subprocess.run([sys.executable, "-m", "scripts.cli", "run", "follow", *FAST,
                           "--json", "--out", str(out_dir)],
                          capture_output=True, text=True, env=env, timeout=120,
                          cwd=Path(__file__).resolve().parents[2])
    assert proc.returncode == 0, proc.stderr
    obj, end = json.JSONDecoder().raw_decode(proc.stdout)
    assert proc.stdout[end:].strip() == ""
    assert isinstance(obj, dict)
    for key in REQUIRED:
        assert key in obj, key
    assert set(obj["step_latency_ms"]) >= {"median", "p95", "max"}
    assert sum(obj["verdicts"].values()) == obj["steps"] == 15
    assert Path(obj["out"]) == out_dir and (out_dir / "trajectory.csv").is_file()


def test_plot_recreates_png_from_csv(capsys, tmp_path, follow_run):
    d = tmp_path / "copy"
    shutil.copytree(follow_run, d)
    png = d / "trajectory.png"
    png.unlink()
    code, out, _ = run(capsys, "plot", str(d))
    assert code == 0 and png.is_file() and png.stat().st_size > 10_000
    assert str(png) in out


def test_plot_missing_or_malformed_files_exit_2(capsys, tmp_path, follow_run):
    code, _, err = run(capsys, "plot", str(tmp_path / "nowhere"))
    assert code == 2 and "not a directory" in err
    bad = tmp_path / "bad"
    bad.mkdir()
    code, _, err = run(capsys, "plot", str(bad))
    assert code == 2 and "summary.json" in err
    (bad / "summary.json").write_text((follow_run / "summary.json").read_text())
    code, _, err = run(capsys, "plot", str(bad))
    assert code == 2 and "trajectory.csv" in err
    (bad / "trajectory.csv").write_text("k,time,gap\n0,0,1\n1,0.2,2\n")
    code, _, err = run(capsys, "plot", str(bad))
    assert code == 2 and "missing column" in err
    text = (follow_run / "trajectory.csv").read_text().replace(",0.2,", ",oops,", 1)
    (bad / "trajectory.csv").write_text(text)
    code, _, err = run(capsys, "plot", str(bad))
    assert code == 2 and "'time' is not a number" in err
    (bad / "summary.json").write_text("{not json")
    code, _, err = run(capsys, "plot", str(bad))
    assert code == 2 and "not valid JSON" in err


@pytest.mark.parametrize(("argv", "known"), [
    (["run", "nope"], ["follow", "stop-and-go", "cut-in"]),
    (["run", "follow", "--adversary", "nope"], ["worst-case", "hard-brake"]),
    (["run", "follow", "--controller", "nope"], ["rhc", "idm"]),
    (["run", "follow", "--set", "nope=1"], ["gap0", "horizon", "d_safe"]),
    (["run", "follow", "--set", "gap0"], ["KEY=VALUE"]),
    (["run", "follow", "--set", "gap0=abc"], ["gap0", "float"]),
])
def test_bad_names_exit_2_and_list_known(capsys, tmp_path, argv, known):
    code, out, err = run(capsys, *argv, "--out", str(tmp_path / "x"))
    assert code == 2
    assert out == ""
    assert err.startswith("rhsim run: error:") and err.count("\n") == 1
    for name in known:
        assert name in err, (name, err)
    assert not (tmp_path / "x").exists()


def test_idm_controller(capsys, tmp_path):
    code, out, _ = run(capsys, "run", "follow", *FAST, "--controller", "idm", "--json",
                       "--out", str(tmp_path / "idm"))
    assert code == 0
    obj = json.loads(out)
    assert obj["controller"] == "idm" and obj["verdicts"].get("idm") == obj["steps"]
    assert {r["verdict"] for r in read_rows(tmp_path / "idm" / "trajectory.csv")[:-1]} == {"idm"}


def test_infeasible_start_is_reported_and_files_written(capsys, tmp_path):
    # 10 m behind a stopped car at 30 m/s: braking at 6 m/s^2 needs 75 m
    out_dir = tmp_path / "inf"
    argv = ["run", "follow", *FAST, "--set", "gap0=10", "--set", "ego_speed0=30",
            "--set", "lead_speed0=0", "--out", str(out_dir)]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    # what was played, read from the record: full braking, not a claim that none exists
    assert "nothing certified at step 0: the uncertified safe action was played " \
           "(u = -6.00 m/s^2, full braking" in out
    assert "no safe controller exists" not in out
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["feasible_start"] is False and summary["verdicts"]["fallback"] >= 1
    for name in ("summary.json", "trajectory.csv", "trajectory.png"):
        assert (out_dir / name).is_file(), name


def test_same_seed_same_trajectory(tmp_path):
    """Determinism (all columns but the wall-clock latency)."""
    rows = []
    for name in ("a", "b"):
        assert main(["run", "follow", *FAST, "--seed", "3", "--out", str(tmp_path / name)]) == 0
        rows.append([{k: v for k, v in r.items() if k != "latency_ms"}
                     for r in read_rows(tmp_path / name / "trajectory.csv")])
    assert rows[0] == rows[1]


# ======================================================================= no run lost (issue 19)

TINY = ["--steps", "3", "--horizon", "3", "--set", "plant=model"]
EXITS_AT_STEP_2 = ("import sys\nclass C:\n    k = 0\n    def act(self, obs):\n        C.k += 1\n"
                   "        if C.k == 3:\n            sys.exit(0)\n        return -1.0\n")


def snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def no_leftovers(parent: Path) -> None:
    """No staging folder or lock file is left beside the runs."""
    left = [p.name for p in parent.iterdir() if ".partial-" in p.name or p.name.endswith(".lock")]
    assert left == []


def test_force_keeps_the_old_run_when_the_new_one_fails(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "follow", *TINY, "--out", str(out)]) == 0
    old = snapshot(out)
    ctrl = tmp_path / "c.py"
    ctrl.write_text(EXITS_AT_STEP_2)
    # fails mid-episode: the old run stays as it was, the attempt goes to r.failed
    code, _, err = run(capsys, "run", "follow", *TINY, "--out", str(out), "--force",
                       "--controller", f"{ctrl}:C")
    assert code == 1 and "Traceback" not in err
    assert snapshot(out) == old
    failed = tmp_path / "r.failed"
    assert f"the old run in {out} is kept" in err and str(failed) in err
    s = json.loads((failed / "summary.json").read_text())
    assert s["status"] == "failed" and s["steps"] == 2 and "sys.exit(0)" in s["failure"]
    assert len(read_rows(failed / "trajectory.csv")) == 3
    # refused before the episode (bad input): nothing written anywhere
    code, _, err = run(capsys, "run", "follow", *TINY, "--out", str(out), "--force",
                       "--set", "gap0=-1")
    assert code == 2 and snapshot(out) == old
    # the episode crashes (an internal error): the old run stays too
    import scenarios.episode as episode

    def crash(*a, **k):
        raise KeyboardInterrupt

    real, episode.run_episode = episode.run_episode, crash
    try:
        assert main(["run", "follow", *TINY, "--out", str(out), "--force"]) == 130
    finally:
        episode.run_episode = real
    assert snapshot(out) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.py", "r", "r.failed"]


def test_force_replaces_only_the_run_files_once_the_new_run_is_written(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "follow", *TINY, "--seed", "1", "--out", str(out)]) == 0
    (out / "episode.gif").write_bytes(b"GIF89a stale")  # an old run's animation
    (out / "notes.txt").write_text("mine")  # not a run's file: never touched
    assert main(["run", "follow", *TINY, "--seed", "2", "--out", str(out), "--force"]) == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 2
    assert not (out / "episode.gif").exists() and (out / "notes.txt").read_text() == "mine"
    no_leftovers(tmp_path)


def test_a_failed_run_into_a_fresh_folder_keeps_what_it_ran(tmp_path, capsys):
    ctrl = tmp_path / "c.py"
    ctrl.write_text(EXITS_AT_STEP_2)
    out = tmp_path / "r"
    code, stdout, err = run(capsys, "run", "follow", *TINY, "--out", str(out), "--quiet",
                            "--controller", f"{ctrl}:C")
    assert code == 1 and stdout.strip() == str(out)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.csv",
                                                      "trajectory.png"]
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    no_leftovers(tmp_path)


def test_a_run_holding_the_folder_refuses_a_second(tmp_path, capsys, monkeypatch):
    """While one run holds --out (its flock), another is refused at once, before any work;
    the default folder is skipped, so it takes the next free one."""
    from scripts.cli.run import _Lock

    out = tmp_path / "r"
    lock = _Lock.take(out)
    try:
        code, _, err = run(capsys, "run", "follow", *TINY, "--out", str(out))
        assert code == 2 and "being written by another rhsim run" in err
        assert len(err.strip().splitlines()) == 1 and not out.exists()
        monkeypatch.chdir(tmp_path)
        (tmp_path / "runs" / "follow-0").mkdir(parents=True)  # empty: claimed, in use
        held = _Lock.take(tmp_path / "runs" / "follow-0")
        try:
            code, stdout, _ = run(capsys, "run", "follow", *TINY, "--quiet")
            assert code == 0 and stdout.strip() == str(Path("runs") / "follow-0-1")
            assert not any((tmp_path / "runs" / "follow-0").iterdir())
        finally:
            held.release()
    finally:
        lock.release()
    assert _Lock.take(out) is not None  # released


def test_concurrent_runs_never_share_a_folder(tmp_path):
    """Two processes into one --out: one runs, the other is refused (exit 2), never both
    exiting 0 with one run lost. (Two runs taking the default folder at once:
    test_a_run_holding_the_folder_refuses_a_second.)"""
    env = {k: v for k, v in os.environ.items() if k != "SDL_VIDEODRIVER"}
    repo = Path(__file__).resolve().parents[2]
    env["PYTHONPATH"] = str(repo)

    def start(*argv):
        return subprocess.Popen([sys.executable, "-m", "scripts.cli", "run", "follow", *TINY,
                                 "--quiet", *argv], cwd=tmp_path, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    procs = [start("--out", "same"), start("--out", "same")]
    done = [(p.communicate(timeout=120), p.returncode) for p in procs]
    assert sorted(d[1] for d in done) == [0, 2], done
    refused = [err for (_, err), code in done if code == 2][0]
    assert "being written by another rhsim run" in refused or "not empty" in refused
    assert json.loads((tmp_path / "same" / "summary.json").read_text())["steps"] == 3
    no_leftovers(tmp_path)


@pytest.mark.parametrize("name, why", [
    ("../../escaped", "path separator"), ("/tmp/abs", "path separator"),
    ("a\\u0000b", "control character"), ("..", "starts with '.'"), ("", "is empty"),
])
def test_a_scenario_name_cannot_leave_runs(tmp_path, capsys, monkeypatch, name, why):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "deep" / "er").mkdir(parents=True)
    f = tmp_path / "deep" / "er" / "s.toml"
    f.write_text(f'[scenario]\nbase = "follow"\nname = "{name}"\n')
    code, _, err = run(capsys, "run", str(f), *TINY)
    assert code == 2 and "[scenario.name]" in err and why in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["deep", "er", "s.toml"]


def test_a_window_longer_than_the_run_is_refused_before_it_runs(tmp_path, capsys, monkeypatch):
    import scenarios.episode as episode

    def boom(*a, **k):
        raise AssertionError("the episode must not start")

    monkeypatch.setattr(episode, "run_episode", boom)
    for key, text in (("guarantee", "gap >= 5 & F[0,4](v >= 0)"), ("assume", "G[0,5](vl >= 0)")):
        code, _, err = run(capsys, "run", "follow", *TINY, "--horizon", "5",
                           "--set", f"{key}={text}", "--out", str(tmp_path / "o"))
        assert code == 2 and f"[{key}]" in err and "more than the run's 3 steps" in err, err
        assert not (tmp_path / "o").exists()
    code, _, err = run(capsys, "sweep", "follow", "--seeds", "0:2", "--set", "steps=3",
                       "--set", "horizon=5", "--set", "guarantee=F[0,4](v >= 0)",
                       "--out", str(tmp_path / "sw"))
    assert code == 2 and "[guarantee]" in err
    import gymnasium as gym

    from synth.errors import ProblemError

    with pytest.raises(ProblemError, match=r"\[guarantee\].*more than the run's 3 steps"):
        gym.make("rhsim/Follow-v0", steps=3, horizon=5, guarantee="F[0,4](v >= 0)")


def test_a_folder_whose_parent_is_read_only_keeps_its_lock_inside(tmp_path, capsys,
                                                                   monkeypatch):
    """``--out /output`` (a container's volume; / not writable): the lock and the staging
    folder go inside the directory, and do not count as its content."""
    import scripts.cli.run as run_mod

    out = tmp_path / "vol"
    out.mkdir()
    real_access = os.access
    monkeypatch.setattr(run_mod.os, "access",
                        lambda p, m: False if Path(p) == tmp_path else real_access(p, m))
    lock = run_mod._Lock.take(out)
    assert lock.lock_path == out / ".rhsim-run.lock"
    try:  # held: refused, even though the folder holds only the lock
        code, _, err = run(capsys, "run", "follow", *TINY, "--out", str(out))
        assert code == 2 and "being written by another rhsim run" in err
    finally:
        lock.release()
    assert main(["run", "follow", *TINY, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["certificates.jsonl", "summary.json",
                                                      "trajectory.csv", "trajectory.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vol"]  # nothing beside it


class _Accelerating:
    """A lead that keeps accelerating at +2 m/s^2 (past the platoon's vl_max = 30)."""

    def reset(self, seed):
        pass

    def __call__(self, k, obs, plan):
        return 2.0


def test_run_names_the_steps_whose_assumption_the_disturbance_broke(capsys, tmp_path,
                                                                    monkeypatch):
    """The platoon's lead at 30 m/s keeps accelerating: step 0 is certified under vl <= 30,
    which the executed +2 m/s^2 breaks (the record's assumption_held false); `rhsim run`
    says so from the record, and the honest follow run says nothing of it."""
    import types

    mod = types.ModuleType("accel_lead_cli")
    mod.Accelerating = _Accelerating
    monkeypatch.setitem(sys.modules, "accel_lead_cli", mod)
    out = tmp_path / "run"
    code, text, _ = run(capsys, "run", "platoon", "--steps", "3", "--adversary",
                        "accel_lead_cli:Accelerating", "--set", "lead_speed0=29.999999999999964",
                        "--set", "ego_speed0=29.999976238723114", "--set",
                        "gap0=11.239987327319", "--set", "budget=10", "--out", str(out))
    assert code == 0
    recs = [json.loads(x) for x in (out / "certificates.jsonl").read_text().splitlines()]
    broken = [r["k"] for r in recs if r["assumption_held"] is False]
    assert broken == [0]
    assert "NOT COVERED 1 certified step (0): the executed disturbance broke" in text, text
    code, text, _ = run(capsys, "run", "follow", "--steps", "3", "--horizon", "5", "--out",
                        str(tmp_path / "honest"))
    assert code == 0 and "NOT COVERED" not in text


def test_lane_change_run_names_the_steps_whose_assumption_the_car_broke(capsys, tmp_path,
                                                                        monkeypatch):
    """Car 1 brakes fully from v1_min: the certified steps after which it is below its assumed
    speed range are named on the summary line (from the records); an honest run names none."""
    import scenarios.lanechange as lc

    code, text, _ = run(capsys, "run", "lane-change", "--steps", "2", "--out",
                        str(tmp_path / "honest"))
    assert code == 0 and "NOT COVERED" not in text
    monkeypatch.setattr(lc, "make_car1_adversary", lambda sc, name, seed: lambda k, x, p: -3.0)
    out = tmp_path / "braking"
    code, text, _ = run(capsys, "run", "lane-change", "--steps", "2", "--set", "v1_0=24",
                        "--out", str(out))
    assert code == 0
    recs = [json.loads(x) for x in (out / "certificates.jsonl").read_text().splitlines()]
    broken = [r["k"] for r in recs if r["assumption_held"] is False]
    assert broken and broken[0] == 0
    shown = ", ".join(map(str, broken))
    assert f"({shown}): the executed disturbance broke the assumption" in text, text
    assert "NOT COVERED" in text
