"""Habits users bring to ``rhsim`` from other command-line tools (issue 20): ``sweep`` takes
``--steps N`` as ``run`` does, no command is a usage error (exit 2), a closed pipe ends the
output quietly, a render with a video driver SDL lacks is a one-line error, and a render
does not print SDL's ``XDG_RUNTIME_DIR`` complaint."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from scripts import sweep
from scripts.cli import main

REPO = Path(__file__).resolve().parents[2]


def rows(out: Path) -> dict:
    with (out / "results.csv").open(newline="") as fh:
        return {sweep.episode_key(r): {k: v for k, v in r.items()
                                       if k not in sweep.TIMING_COLUMNS}
                for r in csv.DictReader(fh)}


# ---------------------------------------------------------------- sweep --steps N


def test_sweep_takes_the_shorthands_as_run_does(tmp_path, capsys):
    """``--steps 2 --horizon 3`` is ``--set steps=2 --set horizon=3``: the same episodes,
    the same rows, and report.md's command in the --set form."""
    common = ["sweep", "follow", "--seeds", "0", "--controller", "idm", "--workers", "1",
              "--quiet"]
    assert main([*common, "--steps", "2", "--horizon", "3", "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--set", "steps=2", "--set", "horizon=3",
                 "--out", str(tmp_path / "b")]) == 0
    a, b = rows(tmp_path / "a"), rows(tmp_path / "b")
    assert a == b and len(a) == 1
    (row,) = a.values()
    assert row["steps"] == "2" and row["horizon"] == "3"
    assert "--set steps=2 --set horizon=3" in (tmp_path / "a" / "report.md").read_text()


@pytest.mark.parametrize("argv, needle", [
    (["--steps", "2", "--set", "steps=3"], "--steps 2 and --set steps=3 disagree"),
    (["--steps", "2", "--grid", "steps=3,4"], "--steps 2 and --grid steps=... both"),
    (["--steps", "two"], "steps"),
])
def test_sweep_shorthand_conflicts_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "bad"
    assert main(["sweep", "follow", "--seeds", "0", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not (out / "results.csv").exists()


# ---------------------------------------------------------------- no command


def test_no_command_is_a_usage_error(capsys):
    assert main([]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("usage: rhsim") and "a command is required" in err
    for name in ("solve", "run", "sweep", "check"):
        assert name in err


# ---------------------------------------------------------------- a closed pipe


def test_a_closed_pipe_ends_quietly():
    """`rhsim run ... --json | head`: the reader is gone before rhsim writes (its end of the
    pipe closed at once), so the write meets EPIPE on any machine; no "Broken pipe" or
    "Exception ignored" on stderr, exit 1 (the Python docs' recipe)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "scripts.cli", "list"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1, err
    assert "Broken pipe" not in err and "BrokenPipeError" not in err, err
    assert "Exception ignored" not in err and err == "", err


def test_a_closed_pipe_in_process_is_exit_1(monkeypatch, capsys):
    """The same through main(): a command whose write raises BrokenPipeError is exit 1 with
    nothing on stderr (not "error: [Errno 32] Broken pipe", which an OSError would give)."""
    from scripts.cli import listing

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(listing, "cmd_list", broken)  # read when main() builds the parser
    assert main(["list"]) == 1
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------- the video driver


def test_a_bad_video_driver_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "bogus")
    out = tmp_path / "r"
    assert main(["run", "follow", "--steps", "1", "--gif", "--out", str(out)]) == 2
    o, err = capsys.readouterr()
    assert o == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("rhsim run: error: --gif: SDL_VIDEODRIVER='bogus': pygame cannot "
                          "render with this video driver")
    assert "set SDL_VIDEODRIVER=offscreen" in err
    assert not out.exists()  # refused before any work


def test_the_world_refuses_bad_drivers(monkeypatch):
    from scenarios.library import get_scenario
    from synth.errors import ProblemError

    for driver, needle in (("bogus", "pygame cannot render"), ("dummy", "black frames")):
        monkeypatch.setenv("SDL_VIDEODRIVER", driver)
        with pytest.raises(ProblemError, match=needle):
            get_scenario("follow").make_world(0, render=True)


def test_a_render_prints_no_xdg_runtime_dir_message(monkeypatch, capfd):
    """Without SDL_VIDEODRIVER (nor XDG_RUNTIME_DIR, nor a display), SDL's driver probe
    prints "XDG_RUNTIME_DIR is invalid or not set" from C; the render now uses the
    offscreen driver and draws a real frame (not one colour) without it. capfd sees the
    C-level stderr."""
    from scenarios.library import get_scenario

    for name in ("XDG_RUNTIME_DIR", "WAYLAND_DISPLAY", "DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("SDL_VIDEODRIVER", "")  # restored after the test; empty = unset
    world = get_scenario("follow").make_world(0, render=True)
    try:
        frame = world.frame()
    finally:
        world.close()
    assert "XDG_RUNTIME_DIR" not in capfd.readouterr().err
    assert frame.ndim == 3 and frame.reshape(-1, 3).std(axis=0).max() > 1.0
    assert os.environ.get("SDL_VIDEODRIVER") == "offscreen"


def test_lane_change_is_listed_as_swept_and_a_bad_sweep_of_it_is_refused_plainly(capsys,
                                                                                 tmp_path):
    """``rhsim list`` names the lane-change scenario (run, swept, audited) and its gym id;
    ``rhsim sweep lane-change`` with a controller it cannot take is a one-line usage error
    (exit 2) naming the ones it can (its sweeps: tests/scripts/test_sweep_lane_change.py)."""
    from scripts.cli import main

    assert main(["list", "scenarios"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "lane-change" in x)
    assert "sweep" in line and "not swept" not in line and "gap-closer" in line
    assert main(["list", "envs"]) == 0
    assert "rhsim/LaneChange-v0" in capsys.readouterr().out
    assert main(["sweep", "lane-change", "--seeds", "1", "--controller", "user.py:C",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "known: rhc, idm" in err and "Traceback" not in err and len(err.splitlines()) == 1
