"""A scenario's objective reaches each window priced over the planned steps only (issue 18).

Oracle: the cost summed by hand along the model's own float simulation (``LinearSystem.simulate``)
with the lead holding its speed, over the planned steps of the window.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mpc.loop import window_problem
from scenarios.library import get_scenario
from synth.objective import ObjectiveError


def test_the_window_prices_its_planned_steps_along_the_nominal_run():
    sc = get_scenario("follow").with_settings({"objective": "abs(v - 30) + 0.5*abs(a) + gap"})
    spec, sysm = sc.spec(), sc.system()
    H = sc.horizon
    past_u, past_w = np.array([[1.0], [-2.0]]), np.array([[0.5], [-1.0]])
    p = window_problem(sysm, spec, H, 0.1, [30.0, 25.0, 25.0], past_u, past_w)
    hp = len(past_u)
    assert p.objective.steps == (hp, hp + H)
    rng = np.random.default_rng(0)
    plan = rng.uniform(-6, 3, size=(H, 1))
    tail = np.tile(spec.tail, (p.horizon - hp - H, 1))
    u = np.vstack([past_u, plan, tail])
    w = np.vstack([past_w, np.zeros((p.horizon - hp, 1))])  # the lead holds its speed
    x = sysm.simulate([30.0, 25.0, 25.0], u, w)
    want = sum(abs(x[k + 1, 1] - 30) + 0.5 * abs(u[k, 0]) + x[k + 1, 0]
               for k in range(hp, hp + H))
    got = p.objective.evaluate(p, [[Fraction(float(v)) for v in row] for row in u])
    assert float(got) == pytest.approx(want, rel=1e-12)


def test_no_objective_by_default_and_bad_ones_name_the_setting():
    from scenarios.library import Scenario

    assert Scenario().spec().objective is None  # a scenario has none unless it says so
    for name in ("follow", "stop-and-go", "cut-in", "platoon"):  # the bundled ones do
        assert get_scenario(name).spec().objective is not None, name
    assert get_scenario("follow").with_settings({"objective": ""}).spec().objective is None
    for text, why in [("abs(v - 30) - abs(a)", "not convex"), ("abs(speed)", "unknown name"),
                      ("v * a", "nonlinear")]:
        with pytest.raises(ObjectiveError, match=why) as info:
            get_scenario("follow").with_settings({"objective": text})
        assert info.value.key == "objective"
