"""``Plans.then_safe`` in integers against the prediction in Fractions
(:func:`synth.systems.step_exact`, the code as it was): the same plans, float for float."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mpc.plans import Plans
from scenarios.library import get_scenario
from synth.exact import exact_value
from synth.systems import step_exact


def _reference(plans: Plans, x, first, H: int) -> np.ndarray:
    plan = np.zeros((H, plans.system.n_u))
    xk = [exact_value(v) for v in x]
    for t in range(H):
        if t == 0 and first is not None:
            plan[t] = plans.clip(np.asarray(first, float).reshape(1, -1))[0]
        else:
            plan[t] = plans.safe_action(np.array([float(v) for v in xk]))
        xk = step_exact(plans.system, xk, plan[t])
    return plan


@pytest.mark.parametrize("name", ["follow", "platoon"])
def test_then_safe_is_the_exact_prediction(name):
    sc = get_scenario(name)
    plans = Plans(sc.system(), sc.spec())
    rng = np.random.default_rng(1)
    for _ in range(40):
        x = rng.uniform([0, 0, 0], [40, 30, 30])
        if rng.random() < 0.3:  # a stopping car: the creep speeds the module docstring means
            x[1] = rng.choice([0.0, 1e-3, 0.2, 1.2])
        first = None if rng.random() < 0.4 else [rng.uniform(-8, 5)]
        H = int(rng.integers(1, 15))
        want = _reference(plans, x, first, H)
        assert np.array_equal(plans.then_safe(x, first, H), want), (x, first, H)
    xf = [Fraction(1, 3), Fraction(7, 5), Fraction(22, 7)]  # exact rows (shifted plans)
    assert np.array_equal(plans.then_safe(xf, None, 8), _reference(plans, xf, None, 8))
