"""Why a run started on the fallback (issue 20): the message is read from step 0's record --
what was played, what each tier tried and why it ended -- and says "proven" only for what a
tier refuted, "not proven within the budget" when a budget ended it, never "no safe
controller exists"."""

from __future__ import annotations

import json

import numpy as np

from mpc.records import Candidate, Decision, Failed, Failure, StepRecord
from scenarios.library import get_scenario
from scripts.cli import main
from scripts.cli.explain import conclusion, explain_start

CONFIG = {"max_calls": 30, "budget": 0.5, "horizon": 3}
SHIFTED_NOTHING = Failed(Decision.SHIFTED, Failure.NOTHING, "no previous plan")


def record(*tiers: Failed, u: float = -6.0) -> StepRecord:
    return StepRecord(0, np.array([u]), Decision.FALLBACK, 1.0, 0, tiers=list(tiers))


def text(rec: StepRecord, scenario="follow") -> str:
    return "\n".join(explain_start(rec, get_scenario(scenario), CONFIG))


def test_budget_exhausted_is_not_proven_and_names_the_budget():
    calls = record(Failed(Decision.DOMINANT, Failure.CALLS, "unknown (calls)"),
                   Failed(Decision.REACTIVE, Failure.TIME, "no time left"), SHIFTED_NOTHING)
    t = text(calls)
    assert "dominant (open-loop plans): not proven within the budget: the oracle-call " \
           "budget ran out (max_calls = 30)" in t
    assert "reactive (affine causal strategies): not proven within the budget: the " \
           "wall-clock budget ran out (budget = 0.5 s)" in t
    assert "so: not proven within the budget: a safe controller may exist" in t
    assert "proven: no" not in t and "exists from the start" not in t
    # one refuted tier does not make a budget-ended step proven
    mixed = [Failed(Decision.DOMINANT, Failure.REFUTED, "none"),
             Failed(Decision.REACTIVE, Failure.CALLS, "unknown")]
    assert conclusion(mixed, CONFIG).startswith("not proven within the budget (no open-loop "
                                                "plan wins: proven): a safe controller may "
                                                "exist")


def test_proven_none_names_only_the_kinds_refuted():
    both = record(Failed(Decision.DOMINANT, Failure.REFUTED, "none (...)"),
                  Failed(Decision.REACTIVE, Failure.REFUTED, "none (...)"), SHIFTED_NOTHING)
    t = text(both)
    assert "so: proven: no open-loop plan and no affine causal strategy of horizon 3 wins " \
           "the window (Lemma 2)" in t
    assert "no safe controller" not in t
    # the reactive tier off: only plans are ruled out, strategies may exist
    off = [Failed(Decision.DOMINANT, Failure.REFUTED, "none"),
           Failed(Decision.REACTIVE, Failure.OFF, "off"), SHIFTED_NOTHING]
    c = conclusion(off, CONFIG)
    assert c.startswith("proven: no open-loop plan of horizon 3 wins")
    assert c.endswith("(Lemma 2); affine causal strategies were off, and may exist")


def test_each_candidate_tried_is_listed_in_order():
    rec = record(Failed(Decision.REACTIVE, Failure.NOT_CERTIFIED, "x",
                        candidate=Candidate.FEEDBACK, label="feedback law"),
                 Failed(Decision.DOMINANT, Failure.TIME, "t"),
                 Failed(Decision.REACTIVE, Failure.REFUTED, "none (the search)"))
    lines = text(rec).splitlines()
    assert [ln.split(" (")[0].strip() for ln in lines[1:3]] == ["reactive", "dominant"]
    assert "feedback law: found one, but the executed floats fail the exact check; proven: " \
           "none has worst-case robustness >= eps (Lemma 2)" in lines[1]


def test_one_refuted_candidate_is_no_proof_of_none():
    """A candidate (the feedback law, the shifted plan) that does not win says nothing of
    the others: only a tier's own search refuted proves none of its kind."""
    fb = Failed(Decision.REACTIVE, Failure.REFUTED, "rho < 0", candidate=Candidate.FEEDBACK,
                label="feedback law")
    shifted = Failed(Decision.SHIFTED, Failure.REFUTED, "refuted (tried as a hint)")
    c = conclusion([fb, shifted], CONFIG)
    assert "proven" not in c and "nothing proves that none exists" in c
    assert "feedback law: refuted (this candidate does not win the window)" in \
        text(record(fb, shifted))
    assert conclusion([Failed(Decision.DOMINANT, Failure.REFUTED, "none"), fb], CONFIG) == \
        "proven: no open-loop plan of horizon 3 wins the window (Lemma 2); affine causal " \
        "strategies were not ruled out, and may exist"


def test_what_was_played_is_the_records_input_and_the_families_law():
    band = text(record(Failed(Decision.DOMINANT, Failure.REFUTED, "none"), u=0.0), "platoon")
    assert "(u = 0.00 m/s^2, the band's feedback law" in band and "braking" not in band
    gap = text(record(Failed(Decision.DOMINANT, Failure.REFUTED, "none"), u=-6.0))
    assert "(u = -6.00 m/s^2, full braking, then the stopping input" in gap


def test_rhsim_run_platoon_without_the_reactive_tier(tmp_path, capsys):
    """The issue's case: `rhsim run platoon --set reactive=false` plays the band law (u from
    trajectory.csv) and says why each tier ended as certificates.jsonl records it."""
    out = tmp_path / "pl"
    assert main(["run", "platoon", "--set", "reactive=false", "--steps", "1",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    u0 = float((out / "trajectory.csv").read_text().splitlines()[1].split(",")[5])
    assert f"played (u = {u0 + 0.0:.2f} m/s^2, the band's feedback law" in printed
    assert "full braking" not in printed and "no safe controller exists" not in printed
    tiers = json.loads((out / "certificates.jsonl").read_text().splitlines()[0])["tiers"]
    dominant = next(t for t in tiers if t.startswith("dominant"))
    if dominant.startswith("dominant: none"):
        assert "dominant (open-loop plans): proven: none" in printed
        assert "so: proven: no open-loop plan of horizon 10 wins the window" in printed
    else:  # the machine was too slow for the 0.5 s budget
        assert "dominant (open-loop plans): not proven within the budget" in printed
    assert "reactive (affine causal strategies): off (--set reactive=false)" in printed
