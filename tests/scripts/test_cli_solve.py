"""``rhsim solve`` through scripts.cli.main: summaries, --json, errors, --version, --help."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import synth
from scripts.cli import main

GAMES = Path(__file__).resolve().parents[2] / "scenarios" / "games"
CAR = str(GAMES / "car_following.toml")
RPS = str(GAMES / "rps_discrete.toml")


def test_summary_of_a_dominant_controller(capsys):
    assert main(["solve", CAR]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    lines = out.splitlines()
    assert lines[0].startswith(f"{CAR}: dominant  (eps-cegis, game dominant, eps 0.1)")
    assert "verified exactly by Z3" in out
    assert sum(ln.strip().startswith("t=") for ln in lines) == 10  # one line per step
    assert "a=" in out and "worst-case robustness:" in out
    assert "oracle calls" in out and "iterations" in out


def test_summary_of_none(capsys):
    assert main(["solve", RPS, "--method", "naive"]) == 0
    out, _ = capsys.readouterr()
    assert out.startswith(f"{RPS}: none  (naive")
    assert "iterations 3," in out


@pytest.mark.parametrize("method", ["eps-cegis", "z3-direct", "memoryless"])
def test_json_is_exactly_one_object(capsys, method):
    assert main(["solve", CAR, "--method", method, "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert out.count("\n") == 1
    obj = json.loads(out)
    assert isinstance(obj, dict)
    for k in ("verdict", "controls", "robustness", "iterations", "oracle_calls", "seconds"):
        assert k in obj, k
    assert obj["verdict"] == "dominant"
    assert len(obj["controls"]) == 10 and all(len(r) == 1 for r in obj["controls"])
    assert isinstance(obj["robustness"], float) and obj["robustness"] >= 0
    assert obj["oracle_calls"] >= 1 and obj["seconds"] >= 0


def test_json_none_has_null_controls(capsys):
    assert main(["solve", RPS, "--json", "--eps", "0.25"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["verdict"] == "none" and obj["controls"] is None and obj["robustness"] is None
    assert obj["eps"] == 0.25


def test_env_dominant_game(capsys):
    assert main(["solve", str(GAMES / "rps_continuous.toml"), "--game", "env-dominant",
                 "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["game"] == "env-dominant" and obj["verdict"] == "none"


def test_tiny_timeout_is_unknown_not_an_error(capsys):
    """Honoured: CAR is dominant without a budget; 1 us runs out before the first oracle
    call on any machine, so the answer is unknown for time (exit 0, not an error)."""
    assert main(["solve", CAR, "--timeout", "1e-6", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["verdict"] == "unknown" and obj["oracle_calls"] == 0
    assert "time budget" in obj["reason"]


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("rhsim solve: error: ")
    return err


def test_bad_file_exits_2_with_file_and_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(CAR).read_text().replace("a = [-6, 3]", "a = [3, -6]"))
    err = _one_line_error(capsys, ["solve", str(bad)])
    assert str(bad) in err and "[bounds.a]" in err


def test_formula_error_is_one_line_with_the_fault_marked(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(CAR).read_text().replace("gap >= 5", "gap >= "))
    err = _one_line_error(capsys, ["solve", str(bad)])
    assert str(bad) in err and "[spec.formula]" in err
    # the caret of the multi-line message becomes an inline marker right at the fault
    assert "(gap >= >>>&" in err


def test_missing_file_exits_2(tmp_path, capsys):
    err = _one_line_error(capsys, ["solve", str(tmp_path / "none.toml")])
    assert "none.toml" in err and "no such file" in err


def test_bad_option_value_exits_2(capsys):
    err = _one_line_error(capsys, ["solve", CAR, "--eps", "-1"])
    assert "eps must be > 0" in err
    err = _one_line_error(capsys, ["solve", CAR, "--timeout", "0"])
    assert "timeout must be > 0" in err


def test_naive_on_boxes_exits_2(capsys):
    err = _one_line_error(capsys, ["solve", CAR, "--method", "naive"])
    assert "finite input sets" in err


def test_unknown_method_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", CAR, "--method", "magic"])
    assert info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"rhsim {synth.__version__}"


def test_help(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "solve" in capsys.readouterr().out


def test_solve_help_lists_options(capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--method", "--game", "--eps", "--timeout", "--json"):
        assert opt in out


def test_no_command_prints_usage_and_exits_2(capsys):
    assert main([]) == 2  # as argparse tools do (tests/scripts/test_cli_habits.py)
    assert "usage: rhsim" in capsys.readouterr().err


def test_reactive_tree_json_and_drawing(tmp_path, capsys):
    png = tmp_path / "tree.png"
    game = str(Path(CAR).parent / "rps_reactive.toml")
    assert main(["solve", game, "--game", "reactive", "--json", "--tree-png", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "reactive"
    tree = out["tree"]
    assert set(tree) == {"u", "branches"} and tree["branches"]
    assert all(set(b) == {"lo", "hi", "child"} for b in tree["branches"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_boxes_png_draws_the_removed_boxes(tmp_path, capsys):
    # the paper's Sec. 3 figure: one controller coordinate (U over the iterations) and two
    from pathlib import Path

    from scripts.cli import main

    games = Path(__file__).resolve().parents[2] / "scenarios" / "games"
    for name in ("rps_continuous.toml", "car_following.toml"):
        png = tmp_path / f"{name}.png"
        assert main(["solve", str(games / name), "--boxes-png", str(png)]) == 0
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["solve", str(games / "rps_reactive.toml"), "--game", "reactive",
                 "--boxes-png", str(tmp_path / "x.png")]) == 2
    assert "--boxes-png" in capsys.readouterr().err


def test_game_affine_prints_a_verified_causal_strategy(capsys):
    # pursuit: no open-loop plan wins; u_1 = w_0 (copy y's move) does. The JSON tree is
    # re-verified here exactly from the printed numbers, at depth 0 (a chain) and 1.
    import json
    from pathlib import Path

    import synth
    from scripts.cli import main
    from synth.exact import verify_affine_tree
    from synth.trees import DecisionTree

    path = Path(__file__).resolve().parents[2] / "scenarios" / "games" / "pursuit.toml"
    problem = synth.Problem.from_toml(path)
    for depth, leaves in (("0", 1), ("1", 2)):
        assert main(["solve", str(path), "--game", "affine", "--depth", depth, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["verdict"] == "reactive" and out["game"] == "affine"
        tree = DecisionTree.from_json(out["tree"])
        assert tree.affine and tree.leaves == leaves  # it reacts, on 2**depth paths
        assert verify_affine_tree(problem, tree)
    assert main(["solve", str(path), "--game", "affine", "--depth", "1"]) == 0
    assert "reactive" in capsys.readouterr().out
    assert main(["solve", str(path), "--game", "affine", "--depth", "7"]) == 2
    assert "--depth" in capsys.readouterr().err
    assert main(["solve", str(path), "--game", "affine", "--depth", "3"]) == 2  # 2 splittable
    assert "too large" in capsys.readouterr().err
    assert main(["solve", str(path), "--game", "reactive", "--depth", "1"]) == 2
    assert main(["solve", str(path), "--game", "dominant"]) == 0
    assert "none" in capsys.readouterr().out  # and open loop cannot win
    assert main(["solve", str(path), "--game", "affine", "--method", "naive"]) == 2


# ------------------------------------------------ the text says what the result holds (#20)

LONG_FLOAT = re.compile(r"\d\.\d{7,}")  # a float printed raw, e.g. 0.028263970999887533


def test_counterexample_counts_agree_with_the_result(capsys):
    """The reason counts the query's counterexamples as the initial sample plus those found,
    and "counterexamples found" is the result's list (synth.solve directly)."""
    res = synth.solve(synth.Problem.from_toml(RPS), game="dominant", method="eps-cegis")
    assert main(["solve", RPS]) == 0
    out = capsys.readouterr().out
    m = re.search(r"against all (\d+) counterexamples \((\d+) initial, (\d+) found\)", out)
    assert m, out
    total, initial, found = map(int, m.groups())
    assert found == len(res.counterexamples) and total == initial + found
    assert initial == 1  # no warm start: one sample of W (eps_cegis._initial_counterexample)
    assert f"counterexamples found {found}," in out
    assert "eps = 0.25 against" in out and "(eps-cegis, game dominant, eps 0.25)" in out


@pytest.mark.parametrize("argv", [["--method", "z3-direct"], ["--method", "memoryless",
                                                                 "--timeout", "0.3"]])
def test_no_margin_is_said_not_printed_as_none(capsys, argv):
    assert main(["solve", CAR, *argv]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.endswith("exact, no eps margin)") and "None" not in first


@pytest.mark.parametrize("argv, budget", [
    (["--timeout", "0.0123456789"], "(budget 0.0123 s)"),
    (["--game", "affine", "--timeout", "0.0123456789"], "time budget of 0.0123 s used up"),
])
def test_budgets_and_times_are_rounded(capsys, argv, budget):
    assert main(["solve", CAR, *argv]) == 0
    out = capsys.readouterr().out
    assert budget in out, out
    assert not LONG_FLOAT.search(out), out
    assert re.search(r", \d[\d.]* s$", out.splitlines()[-1])  # the run time, 3 digits


def test_seconds_and_eps_texts():
    from scripts.cli.solve import eps_text, seconds

    assert [seconds(t) for t in (0.028263970999887533, 1.2449, 125.3, None)] == \
        ["0.0283 s", "1.24 s", "125 s", "-"]
    assert eps_text(0.1) == "eps 0.1" and eps_text(None) == "exact, no eps margin"
