"""``rhsim check SPEC TRACE.csv`` (issue 20, offline monitoring): the robustness over a CSV
trace against values computed by hand or with numpy from the same columns, the exit
statuses, and bad input as one-line errors (exit 2)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from scripts.cli.app import main

TRACE = "time,gap,v,note\n0.0,6,10,a\n0.5,7,9,b\n1.0,5.5,8,c\n1.5,4,7,d\n"


@pytest.fixture
def trace(tmp_path):
    p = tmp_path / "trace.csv"
    p.write_text(TRACE)
    return p


def test_values_by_hand_at_steps_and_times(trace, capsys):
    # G[0,2](gap >= 5) at step 0: min(6, 7, 5.5) - 5 = 0.5; at time 0.5 (step 1):
    # min(7, 5.5, 4) - 5 = -1, violated; F[0,1](v <= 8.5) at step 0: max(8.5-10, 8.5-9)
    for spec, at, want, status in [("G[0,2](gap >= 5)", None, 0.5, 0),
                                   ("G[0,2](gap >= 5)", "0.5", -1.0, 1),
                                   ("F[0,1](v <= 8.5)", None, -0.5, 1),
                                   ("gap >= 5 & v >= 9.5", "0", 0.5, 0)]:
        argv = ["check", spec, str(trace), "--json"] + (["--at", at] if at else [])
        assert main(argv) == status
        out = json.loads(capsys.readouterr().out)
        assert out["robustness"] == pytest.approx(want) and out["satisfied"] == (want >= 0)


def test_subformulas_and_a_recorded_run(tmp_path, capsys):
    rng = np.random.default_rng(3)
    gap = rng.uniform(4, 9, 30)
    p = tmp_path / "run.csv"
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["k", "gap", "verdict"])
        for k, g in enumerate(gap):
            w.writerow([k, repr(float(g)), "dominant"])  # text columns it does not read
    assert main(["check", "G[0,5](gap >= 5)", str(p), "--at", "7", "--subformulas",
                 "--json"]) in (0, 1)
    out = json.loads(capsys.readouterr().out)
    assert out["robustness"] == pytest.approx(gap[7:13].min() - 5)
    subs = {s["formula"]: s["robustness"] for s in out["subformulas"]}
    assert subs["gap >= 5"] == pytest.approx(gap[7] - 5)


@pytest.mark.parametrize("text, args, match", [
    (TRACE, ["G[0,2](speed >= 5)"], "reads 'speed', not a column"),
    (TRACE + "2.0,3\n", ["gap >= 5"], "line 6: 2 cells, the header has 4"),
    (TRACE.replace("5.5,", "abc,"), ["gap >= 5"], "line 4, column 'gap': 'abc' is not a number"),
    (TRACE, ["gap >= 5", "--at", "0.7"], "no row at that time"),
    (TRACE, ["G[0,9](gap >= 5)"], "too short|cannot evaluate"),
    (TRACE, ["gap >="], "gap >="),
    ("", ["gap >= 5"], "empty"),
    (TRACE, ["a >= 0", "--signal", "a=u"], "reads 'u', not a column"),
    (TRACE, ["gap >= 5", "--signal", "a=v"], "reads no signal 'a'"),
    (TRACE, ["gap >= 5", "--signal", "gap"], "expected NAME=COLUMN"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, text, args, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    assert main(["check", args[0], str(p), *args[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    import re

    assert re.search(match, err), err


def test_a_signal_read_from_a_column_of_another_name(trace, capsys):
    """``--signal speed=v`` reads the formula's ``speed`` from the column ``v``: the same
    value as the formula written over ``v`` (G[0,2](v >= 8.5) at step 0: min(10, 9, 8) - 8.5)."""
    assert main(["check", "G[0,2](speed >= 8.5)", str(trace), "--signal", "speed=v",
                 "--json"]) == 1
    got = json.loads(capsys.readouterr().out)["robustness"]
    assert main(["check", "G[0,2](v >= 8.5)", str(trace), "--json"]) == 1
    assert got == json.loads(capsys.readouterr().out)["robustness"] == pytest.approx(-0.5)
