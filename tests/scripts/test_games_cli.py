"""``rhsim games`` (the paper's D drawn or listed) and ``rhsim solve --reactivity``."""

from __future__ import annotations

import pytest

from scripts.cli import main
from synth.games import order_preserving

RPS = "scenarios/games/rps_reactive.toml"


@pytest.mark.parametrize("H", [1, 2, 3])
def test_games_png_is_written(tmp_path, capsys, H):
    out = tmp_path / f"D{H}.png"
    assert main(["games", "--horizon", str(H), "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


@pytest.mark.parametrize("H", [1, 2, 3, 4])
def test_games_text_lists_every_order_preserving_game(capsys, H):
    assert main(["games", "--horizon", str(H), "--text"]) == 0
    out = capsys.readouterr().out.splitlines()
    nodes = [ln for ln in out if ln.startswith("node ")]
    edges = [ln for ln in out if ln.startswith("edge ")]
    assert len(nodes) == len(list(order_preserving(H)))
    assert len(edges) == 2 * (2 ** H - 1)
    assert sum("dominant" in ln for ln in nodes) == 1
    assert sum("fully-reactive" in ln for ln in nodes) == 1
    rules = {ln.split("--")[1] for ln in edges}
    assert rules <= {"UpdateDom", "UpdateReact", "PathToCont", "PathToBot"}


@pytest.mark.parametrize("H", ["0", "6", "-1"])
def test_bad_horizon_exits_2(capsys, H):
    assert main(["games", "--horizon", H]) == 2
    err = capsys.readouterr().err
    assert "--horizon" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("K, code", [("0", 0), ("1", 0), ("2", 2), ("-1", 2)])
def test_solve_reactivity_flag(capsys, K, code):
    assert main(["solve", RPS, "--game", "reactive", "--reactivity", K]) == code
    out, err = capsys.readouterr()
    if code == 2:
        assert "--reactivity" in err and len(err.strip().splitlines()) == 1
    else:
        assert (": none" if K == "0" else ": reactive") in out.splitlines()[0]


def test_reactivity_needs_game_reactive(capsys):
    assert main(["solve", RPS, "--reactivity", "1"]) == 2
    assert "--game reactive" in capsys.readouterr().err
