"""The enums of synth.results and the loop's decisions are strings where it matters: they
compare equal to the strings that callers, CSV files and JSON used before, and serialize as
them."""

from __future__ import annotations

import json

import pytest

import synth
from mpc.loop import CERTIFIED, VERDICTS, Decision
from synth.results import ALL_GAMES, GameKind, Method, SynthResult, Verdict


def test_enums_are_their_strings():
    assert Verdict.DOMINANT == "dominant" and Verdict.NONE == "none"
    assert {str(v) for v in Verdict} == {"dominant", "reactive", "none", "unknown"}
    assert synth.METHODS == ("eps-cegis", "naive", "memoryless", "z3-direct")
    assert synth.GAMES == ("dominant", "env-dominant")
    assert ALL_GAMES == (*synth.GAMES, "reactive", "affine")
    assert Method("z3-direct") is Method.Z3_DIRECT and GameKind("reactive") is GameKind.REACTIVE
    assert VERDICTS == ("dominant", "reactive", "shifted", "fallback")
    assert CERTIFIED == ("dominant", "reactive", "shifted") and Decision.FALLBACK not in CERTIFIED


def test_result_json_writes_plain_strings():
    res = SynthResult(verdict=Verdict.NONE, method=Method.EPS_CEGIS, game=GameKind.DOMINANT)
    text = json.dumps(res.to_json())
    obj = json.loads(text)
    assert obj["verdict"] == "none" and obj["method"] == "eps-cegis" and obj["game"] == "dominant"
    assert json.dumps({"d": Decision.SHIFTED}) == '{"d": "shifted"}'


def test_options_are_typed_and_frozen():
    opts = synth.EpsCegisOptions(candidate="all")
    with pytest.raises(AttributeError):
        opts.candidate = "none"  # frozen
    assert synth.MemorylessOptions().max_rounds == 20
    assert synth.ReactiveOptions().cells == "complete"
