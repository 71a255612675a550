"""synth.linear (exact certificates of the linear fragment, without a solver) against Z3.

Oracle: :func:`synth.exact.certify` / :func:`synth.exact.certify_affine`, which decide the
same questions with Z3 on their own unrolling. ``synth.linear`` is one-sided -- a proof or
"undecided" -- so the properties are: every proof it gives, Z3 confirms (never a wrong
"wins" nor a wrong "not vacuous"); and on the windows it is made for (conjunctions of linear
predicates under a linear assumption: the driving and platoon windows) it decides every
certified step of a closed-loop run.
"""

from __future__ import annotations

import random
from fractions import Fraction

import pytest

import synth
from synth.exact import certify, certify_affine
from synth.linear import certify_linear, certify_linear_affine
from synth.problem import Problem
from synth.stl import Always, And, Eventually, Implies, Not, Or
from synth.systems import Box, LinearSystem

Q = Fraction


def _random_problem(rng: random.Random):
    """A 2-state, 1-input, 1-disturbance game over H = 2..4 steps with a conjunctive window
    formula (often in the fragment) under an optional assumption, and random controls."""
    H = rng.choice([2, 3, 4])
    A = [[Q(1), Q(rng.choice([0, 1, 2]), 2)], [Q(0), Q(1)]]
    B = [[Q(rng.choice([0, 1]), 2)], [Q(1)]]
    C = [[Q(rng.choice([-1, 0, 1]), 2)], [Q(rng.choice([-1, 1]), 2)]]
    sysm = LinearSystem(A, B, C, states=["p", "s"], inputs=["a"], disturbances=["d"])

    def pred():
        name = rng.choice(["p", "s", "p", "a"])
        return synth.pred({name: Q(rng.choice([-1, 1]))}, rng.choice([">=", "<=", ">"]),
                          Q(rng.randint(-4, 4), 2))

    parts = [Always(0, H - 1, pred()), Always(0, H - 1, pred())]
    if rng.random() < 0.3:
        parts.append(Implies(synth.pred({"a": Q(1)}, ">=", Q(0)), Always(0, H - 1, pred())))
    if rng.random() < 0.2:
        parts.append(Or((Eventually(0, H - 1, pred()), Always(0, H - 1, pred()))))
    body = And(tuple(parts))
    assume = None
    if rng.random() < 0.5:
        assume = Always(1, H, synth.pred({"s": Q(1)}, ">=", Q(rng.randint(-3, 0), 2)))
        formula = Implies(assume, body)
    else:
        formula = body
    bounds = {"a": Box(Q(-1), Q(1)), "d": Box(Q(-1), Q(rng.choice([0, 1])))}
    problem = Problem(system=sysm, x0=[Q(rng.randint(-2, 2)), Q(rng.randint(-1, 1))],
                      bounds=bounds, formula=formula, horizon=H)
    controls = [[Q(rng.randint(-4, 4), 4)] for _ in range(H)]
    return problem, controls, assume


def test_every_proof_on_random_windows_is_confirmed_by_z3():
    rng = random.Random(7)
    decided = won = 0
    for _ in range(300):
        problem, controls, assume = _random_problem(rng)
        got = certify_linear(problem, controls, assume)
        z3_won, z3_sat = certify(problem, controls, assume)
        won += z3_won
        if got is not None:
            decided += 1
            assert got == (True, True if assume is not None else None), (problem, controls)
            assert z3_won and (assume is None or z3_sat), (problem.formula, controls)
    # the fragment is not empty: most winning plans of these conjunctive games are proved
    assert won > 30 and decided >= won // 2, (decided, won)


def test_every_proof_of_a_random_affine_strategy_is_confirmed_by_z3():
    rng = random.Random(11)
    decided = 0
    for _ in range(200):
        problem, controls, assume = _random_problem(rng)
        H = problem.horizon
        v = [[Q(rng.randint(-2, 2), 4)] for _ in range(H)]
        K = [[[Q(rng.randint(-1, 1), 4) for _ in range(t)]] for t in range(H)]
        got = certify_linear_affine(problem, v, K, assume)
        if got is not None:
            decided += 1
            z3_won, z3_sat = certify_affine(problem, v, K, assume)
            assert z3_won and (assume is None or z3_sat), (problem.formula, v, K)
    assert decided > 10


def test_a_losing_plan_is_never_proved():
    # p' = p + a + d, d in [-1, 1]: p_1 >= 0 from p_0 = 0 needs a >= 1
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["p"], inputs=["a"], disturbances=["d"])
    phi = Always(1, 1, synth.pred({"p": 1}, ">=", 0))
    problem = Problem(system=sysm, x0=[0], bounds={"a": [-2, 2], "d": [-1, 1]},
                      formula=phi, horizon=1)
    assert certify_linear(problem, [[Q(1)]]) == (True, None)
    assert certify_linear(problem, [[Q(999, 1000)]]) is None
    # strict: p_1 > 0 needs a > 1
    strict = problem.replace(formula=Always(1, 1, synth.pred({"p": 1}, ">", 0)))
    assert certify_linear(strict, [[Q(1)]]) is None
    assert certify_linear(strict, [[Q(1001, 1000)]]) == (True, None)


def test_the_assumption_is_used_through_exact_duals_and_its_witness():
    # p' = p + d, d in [-1, 1], assuming p_1 >= -1/2: then p_1 >= -1/2 is guaranteed (only
    # through the assumption: the box alone allows p_1 = -1)
    sysm = LinearSystem([[1]], [[0]], [[1]], states=["p"], inputs=["a"], disturbances=["d"])
    assume = Always(1, 1, synth.pred({"p": 1}, ">=", Q(-1, 2)))
    guarantee = Always(1, 1, synth.pred({"p": 2}, ">=", -1))
    problem = Problem(system=sysm, x0=[0], bounds={"a": [0, 0], "d": [-1, 1]},
                      formula=Implies(assume, guarantee), horizon=1)
    assert certify_linear(problem, [[Q(0)]], assume) == (True, True)
    assert certify(problem, [[Q(0)]], assume) == (True, True)
    # an assumption no disturbance meets is not proved satisfiable (vacuous certificates are
    # never issued by the fast path)
    never = Always(1, 1, synth.pred({"p": 1}, ">=", 2))
    vacuous = problem.replace(formula=Implies(never, guarantee))
    assert certify_linear(vacuous, [[Q(0)]], never) is None
    assert certify(vacuous, [[Q(0)]], never) == (True, False)


def test_outside_the_fragment_is_undecided():
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["p"], inputs=["a"], disturbances=["d"])
    two_open = Or((Always(1, 1, synth.pred({"p": 1}, ">=", 5)),
                   Always(1, 1, synth.pred({"p": 1}, "<=", -5))))
    problem = Problem(system=sysm, x0=[0], bounds={"a": [-1, 1], "d": [-1, 1]},
                      formula=Not(Not(two_open)), horizon=1)
    assert certify_linear(problem, [[Q(0)]]) is None


@pytest.mark.slow
@pytest.mark.parametrize("name, adversary", [("follow", "hard-brake"),
                                             ("stop-and-go", "stop-and-go"),
                                             ("platoon", "worst-case")])
def test_every_certified_step_of_a_driving_run_is_decided_and_agrees(name, adversary):
    from mpc.loop import window_problem
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    sc = get_scenario(name).with_settings({"steps": "12", "budget": "60"})  # no clock bound
    run = run_episode(sc, 0, adversary=adversary)
    spec, sysm = sc.spec(), sc.system()
    checked = 0
    for rec in run.records:
        cert = rec.certificate
        assert cert is not None
        hp = len(cert.past_u)
        p = window_problem(sysm, spec, sc.horizon, sc.rhc_config().eps, cert.x_start,
                           cert.past_u, cert.past_w)
        assume = spec.window_assumption(sysm, hp, sc.horizon)
        if cert.controls is not None:
            got, want = certify_linear(p, cert.controls, assume), certify(p, cert.controls, assume)
        else:
            v = [[Q(x) for x in row] for row in cert.strategy["v"]]
            K = [[[Q(g) for g in r] for r in Kk] for Kk in cert.strategy["K"]]
            got, want = certify_linear_affine(p, v, K, assume), certify_affine(p, v, K, assume)
        assert got == want == (True, True), (rec.k, got, want)
        checked += 1
    assert checked == 12


def test_a_disjunction_of_undecided_parts_is_proved_through_one_option_only():
    """``(p >= 1 | s >= -1)`` with both sides moved by the disturbance: proved when one side
    holds for every ``w`` (Z3 agrees), undecided -- never wrong -- when the disturbances
    split between the sides (Z3 still proves it)."""
    sysm = LinearSystem([[Q(1), Q(0)], [Q(0), Q(1)]], [[Q(0)], [Q(0)]], [[Q(1)], [Q(1)]],
                        states=["p", "s"], inputs=["a"], disturbances=["d"])
    disj = Or((synth.pred({"p": Q(1)}, ">=", Q(1)), synth.pred({"s": Q(1)}, ">=", Q(-1))))
    bounds = {"a": Box(Q(-1), Q(1)), "d": Box(Q(-1), Q(1))}
    # from (0, 5): s' = 5 + d >= 4 for every d, while p' = d is undecided
    one = Problem(system=sysm, x0=[Q(0), Q(5)], bounds=bounds, formula=Always(1, 1, disj),
                  horizon=1)
    assert certify_linear(one, [[Q(0)]]) == (True, None)
    assert certify(one, [[Q(0)]])[0]
    # from (1, -1): p' = 1 + d >= 1 iff d >= 0, and -s' = 1 - d >= 1 iff d <= 0: each side
    # wins half of W, neither all of it
    split = Or((synth.pred({"p": Q(1)}, ">=", Q(1)), synth.pred({"s": Q(-1)}, ">=", Q(1))))
    two = Problem(system=sysm, x0=[Q(1), Q(-1)], bounds=bounds, formula=Always(1, 1, split),
                  horizon=1)
    assert certify_linear(two, [[Q(0)]]) is None
    assert certify(two, [[Q(0)]])[0]


def test_the_kept_box_minimum_is_the_box_minimum():
    """``_Window.box_min`` (the free disturbances' part kept across windows) against
    ``_box_min`` over the window's box in its current units, on windows with fixed steps."""
    import numpy as np

    from synth.linear import _box_min, _Window

    rng = random.Random(13)
    for _ in range(60):
        problem, controls, _ = _random_problem(rng)
        H = problem.horizon
        points = [Q(rng.randint(-4, 0), 4) for t in range(H)]  # inside d's set [-1, 0..1]
        fixed = {("d", t): Box(points[t], points[t]) for t in range(H) if rng.random() < 0.4}
        problem = problem.replace(step_bounds=fixed)
        win = _Window.of(problem)
        for _ in range(3):
            win.plan([Q(rng.randint(-4, 4), 2 ** rng.randint(0, 6)) for _ in range(H)])
            g = np.array([rng.randint(-5, 5) for _ in range(H)], dtype=object)
            assert win.box_min(g) == _box_min(g, win.lo_i, win.hi_i)
