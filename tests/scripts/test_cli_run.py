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
    assert "no safe controller exists from the start state" in out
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
