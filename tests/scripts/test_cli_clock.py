"""``rhsim solve --timeout`` counts from the start of the command (synth.clock): a budget the
command has already spent before the solve (here: a clock started long ago, injected) stops
the encodings with verdict "unknown", stop "time". No timed assertions."""

from __future__ import annotations

import json
import time
import types
from pathlib import Path

import scripts.cli.solve as cli_solve
from scripts.cli import main

CAR = str(Path(__file__).resolve().parents[2] / "scenarios" / "games" / "car_following.toml")


def test_the_budget_counts_from_the_start_of_the_command(monkeypatch, capsys):
    assert main(["solve", CAR, "--timeout", "60", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "dominant"  # time enough
    # the command's clock started 1000 s ago: a 60 s budget is spent before the solve
    monkeypatch.setattr(cli_solve, "time", types.SimpleNamespace(
        perf_counter=lambda: time.perf_counter() - 1000))
    for game in ("dominant", "affine"):
        assert main(["solve", CAR, "--timeout", "60", "--json", "--game", game]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["verdict"] == "unknown" and out["stop"] == "time", out["reason"]
        assert out["controls"] is None
    # without --timeout (and none in the file) there is no clock to run out
    assert main(["solve", CAR, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "dominant"
