"""Temporal operators in a scenario's guarantee run end to end (issue 18, "Temporal guarantees
in the loop"): the loop certifies its windows, the run is written and passes ``rhsim audit``
(tests/conftest.py audits every written run), and the judged robustness equals the
reference semantics (``synth.reference.robustness_naive``, by the definitions) over every
instance whose window fits in the run.
"""

from __future__ import annotations

import pytest

from scenarios.episode import run_episode
from scenarios.library import get_scenario
from synth.reference import robustness_naive
from synth.stl import horizon

GUARANTEES = {
    "F": "gap >= 5 & v >= 0 & v <= 40 & F[0,3](v <= 39)",
    "G": "gap >= 5 & v >= 0 & G[0,2](v <= 40)",
    "U": "gap >= 5 & v >= 0 & v <= 40 & (v >= 0 U[0,2] gap >= 6)",
    "nested": "gap >= 5 & v >= 0 & G[0,2](F[0,1](v <= 40))",
}


@pytest.mark.parametrize("op", sorted(GUARANTEES))
def test_a_temporal_guarantee_runs_is_written_and_judged_by_the_definitions(op, tmp_path):
    sc = get_scenario("follow").with_settings({"guarantee": GUARANTEES[op], "steps": "10",
                                               "budget": "60", "plant": "model"})
    res = run_episode(sc, 0, adversary="hard-brake")
    assert all(r.certificate is not None for r in res.records), [r.tiers for r in res.records]
    res.write(tmp_path / op)  # rows for every step, and the audit (conftest)
    phi = sc.spec().phi
    n = len(res.u)
    trace = {"gap": res.states[:, 0], "v": res.states[:, 1], "vl": res.states[:, 2],
             "a": list(res.u) + [res.u[-1]], "al": list(res.w) + [res.w[-1]]}
    decided = [robustness_naive(phi, trace, t) for t in range(n + 1 - horizon(phi))]
    assert res.robustness == pytest.approx(min(decided), abs=1e-9)
    assert len(res.robustness_so_far) == n
