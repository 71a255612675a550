"""synth.linear.robust_plan: the objective-best plan of the linear fragment, against brute force.

Oracles: a grid of plans whose worst case is decided by enumerating the disturbance box's
vertices (the spec is linear in w, so the vertices are the worst cases) and whose cost is
:meth:`synth.objective.Objective.evaluate`; and synth.exact (Z3) for the returned plan.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np

import synth
from synth.exact import certify, verify
from synth.linear import robust_plan
from synth.problem import Problem
from synth.stl import Always, And
from synth.systems import LinearSystem

Q = Fraction


def _problem():
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["p"], inputs=["a"], disturbances=["d"])
    phi = And((Always(1, 2, synth.pred({"p": 1}, ">=", 0)),
               Always(1, 2, synth.pred({"p": 1}, "<=", 4))))
    return Problem(system=sysm, x0=[1], bounds={"a": [-2, 2], "d": [Q(-1, 2), Q(1, 2)]},
                   formula=phi, horizon=2, objective="abs(p - 3) + 0.5*abs(a)")


def _wins_by_vertices(problem, u) -> bool:
    for d in itertools.product([Q(-1, 2), Q(1, 2)], repeat=2):
        p = Q(1)
        for t in range(2):
            p = p + u[t] + d[t]
            if not 0 <= p <= 4:
                return False
    return True


def test_the_plan_is_no_worse_than_any_winning_plan_of_a_grid():
    problem = _problem()
    grid = [Q(k, 8) for k in range(-16, 17)]
    best = min(problem.objective.evaluate(problem, [[a0], [a1]])
               for a0 in grid for a1 in grid if _wins_by_vertices(problem, [a0, a1]))
    plan = robust_plan(problem, [[Q(0)], [Q(0)]])
    assert plan is not None
    assert verify(problem, plan)  # Z3: it wins against every disturbance
    cost = problem.objective.evaluate(problem, plan)
    assert cost <= best + Q(1, 10**6), (float(cost), float(best))
    assert cost <= problem.objective.evaluate(problem, [[Q(0)], [Q(0)]])


def test_a_warm_start_that_does_not_win_gives_nothing():
    problem = _problem()
    assert robust_plan(problem, [[Q(2)], [Q(2)]]) is None  # p reaches 5 > 4


def test_driving_windows_optimum_is_certified_and_beats_its_warm_start():
    from mpc.loop import window_problem
    from scenarios.library import get_scenario

    sc = get_scenario("follow").with_settings({"objective": "abs(v - 30) + 0.1*abs(a)"})
    spec, sysm = sc.spec(), sc.system()
    for x0 in ([30.0, 25.0, 25.0], [60.0, 20.0, 30.0]):
        p = window_problem(sysm, spec, sc.horizon, 0.1, x0)
        assume = spec.window_assumption(sysm, 0, sc.horizon)
        x = np.array(x0)
        safe = []  # full braking held: the safe plan's first rows, then the tail
        for _ in range(p.horizon):
            safe.append([Q(float(spec.safe_action(x)[0]))])
            x = sysm.A @ x + sysm.B[:, 0] * float(safe[-1][0])
        warm = safe[:sc.horizon] + [[Q(float(spec.tail[0]))]] * (p.horizon - sc.horizon)
        assert certify(p, warm, assume) == (True, True)
        plan = robust_plan(p, warm)
        assert plan is not None
        assert certify(p, plan, assume) == (True, True)  # Z3 confirms the optimum wins
        assert p.objective.evaluate(p, plan) < p.objective.evaluate(p, warm)
