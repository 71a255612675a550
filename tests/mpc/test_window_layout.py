"""The window problem's layout made once (``mpc.spec.window_problem`` with its prototype,
``synth.Problem.with_data``) against the problem built from scratch.

Oracle: ``synth.Problem(...)`` constructed directly with the same arguments (the code as it
was: every field compared), and the constructor's own errors for bad data.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mpc.spec as ms
import synth
from mpc.spec import window_problem
from scenarios.library import get_scenario
from synth.errors import ProblemError, ProblemTypeError
from synth.exact import exact_value
from synth.systems import Box


def _scratch(system, spec, H, eps, x_start, past_u, past_w) -> synth.Problem:
    """window_problem as it was before the layout was kept: everything built anew."""
    past_u = np.asarray(past_u, float).reshape(-1, system.n_u)
    past_w = np.asarray(past_w, float).reshape(-1, system.n_w)
    hp, M = len(past_u), spec.lookahead(system)
    fixed = {}
    for t in range(hp):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = Box(exact_value(past_u[t, i]), exact_value(past_u[t, i]))
        for i, n in enumerate(system.disturbances):
            fixed[(n, t)] = Box(exact_value(past_w[t, i]), exact_value(past_w[t, i]))
    for t in range(hp + H, hp + H + M):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = Box(exact_value(spec.tail[i]), exact_value(spec.tail[i]))
    objective = None if spec.objective is None else spec.objective.over(hp, hp + H)
    return synth.Problem(system=system, x0=[exact_value(v) for v in x_start],
                         bounds=spec.bounds, formula=spec._window_formula(system, hp, H),
                         horizon=hp + H + M, eps=eps, step_bounds=fixed, objective=objective)


FIELDS = ("x0", "bounds", "formula", "horizon", "eps", "step_bounds", "objective", "source",
          "options")


@pytest.mark.parametrize("name", ["follow", "platoon"])
def test_the_kept_layout_builds_the_same_problem(name):
    sc = get_scenario(name)
    system, spec = sc.system(), sc.spec()
    rng = np.random.default_rng(0)
    H, eps = 5, sc.eps
    for hp in (0, 1, 3, 3, 3, 0):  # the same layout again, other numbers
        x = rng.uniform([5, 10, 10], [30, 25, 25])
        pu = rng.uniform(-6, 3, (hp, 1))
        pw = np.round(rng.uniform(-2, 2, (hp, 1)), 1)  # repeated values share their Box
        got = window_problem(system, spec, H, eps, x, pu, pw)
        want = _scratch(system, spec, H, eps, x, pu, pw)
        for f in FIELDS:
            assert getattr(got, f) == getattr(want, f), (name, hp, f)
        assert got.lipschitz == want.lipschitz


def test_with_data_checks_what_the_constructor_checks():
    sc = get_scenario("follow")
    system, spec = sc.system(), sc.spec()
    proto = window_problem(system, spec, 4, sc.eps, [10.0, 20.0, 20.0])
    cases = [
        ([1.0, 2.0], {}, ProblemError, "x0 has 2 entries"),
        ([1.0, math.nan, 2.0], {}, Exception, "finite"),
        ([1.0, 2e10, 2.0], {}, ProblemError, "too large"),
        ("abc", {}, ProblemTypeError, "x0 must be a list"),
        ([1.0, 2.0, 3.0], {("zz", 0): Box(0, 0)}, ProblemError, "step bound for 'zz'"),
        ([1.0, 2.0, 3.0], {("a", 99): Box(0, 0)}, ProblemError, "step bound for 'a' at step 99"),
        ([1.0, 2.0, 3.0], {("a", 0): [1, 0]}, ProblemError, "empty interval"),
        ([1.0, 2.0, 3.0], [], ProblemTypeError, "step_bounds must be a mapping"),
    ]
    for x0, steps, err, text in cases:
        with pytest.raises(err, match=text):
            proto.with_data(x0, steps)
        with pytest.raises(err, match=text):  # the constructor says the same
            proto.replace(x0=x0, step_bounds=steps)
    ok = proto.with_data([1.0, 2.0, 3.0], {("a", 0): [0, 1]})
    assert ok.x0 == proto.replace(x0=[1.0, 2.0, 3.0]).x0
    assert ok.step_bounds == {("a", 0): Box(0, 1)}


def test_a_bounds_mapping_changed_in_place_is_not_served_stale():
    sc = get_scenario("follow")
    system, spec = sc.system(), sc.spec()
    before = window_problem(system, spec, 3, sc.eps, [10.0, 20.0, 20.0])
    old = dict(spec.bounds)
    try:
        spec.bounds["al"] = [-1.0, 1.0]  # a frozen Spec, but its mapping is a dict
        after = window_problem(system, spec, 3, sc.eps, [10.0, 20.0, 20.0])
        assert after.bounds["al"] == Box(-1, 1) != before.bounds["al"]
    finally:
        spec.bounds.clear()
        spec.bounds.update(old)
        ms._MEMO.clear()


def test_bounds_given_as_arrays_are_compared_not_truth_tested():
    sc = get_scenario("follow")
    system, spec0 = sc.system(), sc.spec()
    from dataclasses import replace

    spec = replace(spec0, bounds={"a": np.array([-6.0, 3.0]), "al": np.array([-6.0, 3.0])})
    p1 = window_problem(system, spec, 3, sc.eps, [10.0, 20.0, 20.0])
    p2 = window_problem(system, spec, 3, sc.eps, [11.0, 20.0, 20.0])  # the kept prototype
    assert p2.bounds == p1.bounds and p2.x0[0] == 11
    spec.bounds["al"][0] = -5.0  # an array changed in place: not served stale
    p3 = window_problem(system, spec, 3, sc.eps, [11.0, 20.0, 20.0])
    assert p3.bounds["al"] == Box(-5, 3)
