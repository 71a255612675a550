"""synth.compiled (a window formula compiled once into leaf arrays and a tree) against the
walkers it replaced in the loop's hot path, kept here as the oracles: ``_Linearize`` (the
exact certificate's linearization) and ``_Select`` (the plan search's region).

Oracle: the walkers themselves, visiting the formula node by node on the same window. On
random formulas over every node type (nested conjunctions, disjunctions, implications with
non-predicate premises, negations, ``F``, ``G``, ``U``, constants, instances that read
outside the run) and random plans, strategies and warm starts, the compiled walk must give
the identical answer: the same truth value or the same rows in the same order, the same
region and ``chose`` flag, and the same worst-case bounds asked in the same order (which
LPs a step solves, and in which order, is part of what it does).
"""

from __future__ import annotations

import random
from fractions import Fraction

import numpy as np

import synth
from synth.compiled import Alternatives, Compiled, _any, _holds
from synth.linear import _SELECT_TOL, _box_min, _Window
from synth.problem import Problem
from synth.stl import Always, And, BoolConst, Eventually, Formula, Implies, Not, Or, Pred, Until
from synth.systems import Box, LinearSystem
from synth.visitor import FormulaVisitor

Q = Fraction


# --------------------------------------------------------------------------- the oracles

class _Linearize(FormulaVisitor):
    """The node-by-node walk ``synth.linear`` used before the compiled formula (the
    reference of ``Compiled.linearize``): each node at a step, with the controls fixed."""

    __slots__ = ("win", "c")

    def __init__(self, win: _Window, c):
        self.win, self.c = win, c

    def visit_pred(self, phi: Pred, t: int):
        inst = self.win.lin.instance(phi, t)
        if inst is None:
            return None
        g, f = self.win.row(self.c, inst)
        return _holds(f, inst[4]) if not any(g) else [(g, f, inst[4])]

    def visit_bool_const(self, phi: BoolConst, t: int):
        return phi.value

    def visit_not(self, phi: Not, t: int):
        if isinstance(phi.arg, Pred):
            return self.visit(self.win.lin.negated(phi.arg), t)
        got = self.visit(phi.arg, t)
        return (not got) if isinstance(got, bool) else None

    def visit_and(self, phi: And, t: int):
        return _all(self.visit(f, t) for f in phi.args)

    def visit_or(self, phi: Or, t: int):
        return _any(self.visit(f, t) for f in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return _any(self.visit(f, t) for f in (Not(phi.lhs), phi.rhs))

    def visit_always(self, phi: Always, t: int):
        return _all(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_eventually(self, phi: Eventually, t: int):
        return _any(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_formula(self, phi: Formula, t: int):
        return None  # Until, and anything else: outside the fragment



def _all(parts):
    """A conjunction of linearized parts (the walker's)."""
    rows: list = []
    for got in parts:
        if got is None or got is False:
            return got
        if got is not True:
            rows.extend(got)
    return rows if rows else True



class _Select(FormulaVisitor):
    """The rows of :class:`_Region` for one formula at a step, or ``None`` when it is not
    provably true at the warm start: the node-by-node walk the plan search used before the
    compiled formula (the reference of ``Compiled.select``)."""

    __slots__ = ("win", "u0", "x0", "prover", "chose")

    def __init__(self, win: _Window, u0, prover):
        self.win, self.prover = win, prover
        self.chose = False  # a disjunct after the first was chosen somewhere
        self.u0 = np.array([float(v) for v in u0])
        self.x0 = np.array([float(v) for v in win.x0])

    def visit_pred(self, phi: Pred, t: int):
        lin = self.win.lin
        inst = lin.instance(phi, t)
        if inst is None:
            return None
        gw, strict = inst[2], inst[4]
        gx, gu, c, n = lin.instance_float(phi, t)
        fixed = (gx @ self.x0 if len(gx) else 0.0) + c
        m = self.prover.float_bound(gw) / n if any(gw) else 0.0
        # gu . u + fixed + m >= 0 (> 0) wins the instance against every w (in floats: a
        # warm start within _SELECT_TOL of a row still selects it; the plan is certified)
        rhs = -(fixed + m)
        at_u0 = gu @ self.u0 if len(gu) else 0.0
        slack = at_u0 - rhs
        if slack < -_SELECT_TOL * (1.0 + abs(rhs)):
            return None
        return [(gu, rhs, strict, max(slack, 0.0))] if gu.any() else []

    def visit_bool_const(self, phi: BoolConst, t: int):
        return [] if phi.value else None

    def visit_not(self, phi: Not, t: int):
        return self.visit(self.win.lin.negated(phi.arg), t) if isinstance(phi.arg, Pred) \
            else None

    def visit_and(self, phi: And, t: int):
        return self._all(self.visit(f, t) for f in phi.args)

    def visit_always(self, phi: Always, t: int):
        return self._all(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_or(self, phi: Or, t: int):
        return self._first(self.visit(f, t) for f in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return self._first(self.visit(f, t) for f in (phi.rhs, Not(phi.lhs)))

    def visit_eventually(self, phi: Eventually, t: int):
        return self._first(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_formula(self, phi: Formula, t: int):
        return None

    @staticmethod
    def _all(parts):
        rows: list = []
        for got in parts:
            if got is None:
                return None
            rows.extend(got)
        return rows

    def _first(self, parts):
        for i, got in enumerate(parts):
            if got is not None:
                self.chose |= i > 0  # at the optimum an earlier disjunct may hold instead
                return got
        return None


# --------------------------------------------------------------------------- the tests


def _system(rng: random.Random) -> LinearSystem:
    A = [[Q(1), Q(rng.choice([0, 1, 2]), 2)], [Q(0), Q(1)]]
    B = [[Q(rng.choice([0, 1]), 2)], [Q(1)]]
    C = [[Q(rng.choice([-1, 0, 1]), 2)], [Q(rng.choice([-1, 1]), 2)]]
    return LinearSystem(A, B, C, states=["p", "s"], inputs=["a"], disturbances=["d"])


def _formula(rng: random.Random, H: int, depth: int = 0):
    def pred():
        name = rng.choice(["p", "s", "p", "a", "d"])
        return synth.pred({name: Q(rng.choice([-1, 1, 2]))}, rng.choice([">=", "<=", ">", "<"]),
                          Q(rng.randint(-4, 4), 2))

    if depth >= 3 or rng.random() < 0.3:
        return pred() if rng.random() < 0.93 else BoolConst(rng.random() < 0.5)
    kind = rng.choice(["and", "and", "or", "implies", "not", "always", "eventually", "until"])
    sub = lambda: _formula(rng, H, depth + 1)  # noqa: E731
    a, b = sorted(rng.sample(range(0, H + 2), 2))  # sometimes past the run's end
    if kind == "and":
        return And(tuple(sub() for _ in range(rng.randint(2, 3))))
    if kind == "or":
        return Or(tuple(sub() for _ in range(rng.randint(2, 3))))
    if kind == "implies":
        return Implies(sub(), sub())
    if kind == "not":
        return Not(sub())
    if kind == "always":
        return Always(a, b, sub())
    if kind == "eventually":
        return Eventually(a, b, sub())
    return Until(a, b, sub(), sub())


def _window(rng: random.Random):
    H = rng.choice([2, 3, 4])
    bounds = {"a": Box(Q(-1), Q(1)), "d": Box(Q(-1), Q(rng.choice([0, 1])))}
    # the window's numbers from a problem; the walked formula may read past its run (the
    # problem would refuse it: the walkers then answer None)
    problem = Problem(system=_system(rng), x0=[Q(rng.randint(-4, 4), 2), Q(rng.randint(-2, 2))],
                      bounds=bounds, formula=synth.pred({"p": Q(1)}, ">=", Q(-100)), horizon=H)
    return problem, _Window.of(problem), _formula(rng, H)


def _same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_item(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _same_item(x, y) -> bool:
    if isinstance(x, Alternatives) or isinstance(y, Alternatives):
        return (isinstance(x, Alternatives) and isinstance(y, Alternatives)
                and len(x) == len(y) and all(_same(p, q) for p, q in zip(x, y, strict=True)))
    (ga, fa, sa), (gb, fb, sb) = x, y
    return list(ga) == list(gb) and fa == fb and sa == sb


def test_the_compiled_linearization_is_the_walkers_on_random_formulas():
    rng = random.Random(3)
    kinds = set()
    for _ in range(400):
        problem, win, phi = _window(rng)
        H = problem.horizon
        if rng.random() < 0.5:
            c = win.plan([Q(rng.randint(-4, 4), 4) for _ in range(H)])
        else:
            v = [[Q(rng.randint(-2, 2), 4)] for _ in range(H)]
            K = [[[Q(rng.randint(-1, 1), 4) for _ in range(t)]] for t in range(H)]
            c = win.strategy(v, K)
        want = _Linearize(win, c).visit(phi, 0)
        got = Compiled.of(win.lin, phi).linearize(win, c)
        assert _same(got, want), (phi, got, want)
        if isinstance(want, list):
            kinds.add("rows" if all(not isinstance(x, Alternatives) for x in want)
                      else "alternatives")
        else:
            kinds.add(repr(want))
    assert kinds == {"rows", "alternatives", "True", "False", "None"}, kinds  # every kind met


class _LoggedBounds:
    """What _Select reads of a prover: a deterministic stand-in for the LP's worst case
    (the box's), each gain asked logged."""

    def __init__(self, win, log: list):
        self.win, self.log = win, log

    def float_bound(self, g) -> float:
        self.log.append(id(g))
        return float(_box_min(g, self.win.lo_i, self.win.hi_i)) / float(self.win.V)


def test_the_compiled_selection_is_the_walkers_and_asks_the_same_bounds():
    rng = random.Random(5)
    answers = set()
    for _ in range(400):
        problem, win, phi = _window(rng)
        H = problem.horizon
        win._scale([])
        u0 = [Q(rng.randint(-4, 4), 4) for _ in range(H)]
        walker_log, compiled_log = [], []
        walker = _Select(win, u0, _LoggedBounds(win, walker_log))
        want = walker.visit(phi, 0)
        rows, chose, _ = Compiled.of(win.lin, phi).select(
            np.array([float(v) for v in win.x0]), np.array([float(v) for v in u0]),
            _LoggedBounds(win, compiled_log).float_bound, _SELECT_TOL)
        assert (rows is None) == (want is None), phi
        assert chose == walker.chose, phi
        assert walker_log == compiled_log, phi
        if want is not None:
            assert len(rows) == len(want)
            for (gu, rhs, st, sl), (gu2, rhs2, st2, sl2) in zip(rows, want, strict=True):
                assert gu is gu2 and st == st2
                assert abs(rhs - rhs2) <= 1e-12 * (1 + abs(rhs2)), (rhs, rhs2)
                assert abs(sl - sl2) <= 1e-12 * (1 + abs(sl2)), (sl, sl2)
        answers.add("none" if want is None else ("rows" if want else "empty"))
    assert answers == {"none", "rows", "empty"}, answers


def test_free_of_u_is_whether_some_instance_reads_an_input_or_outside_the_run():
    from synth.stl import read_times

    rng = random.Random(11)
    seen = set()
    for _ in range(300):
        problem, win, phi = _window(rng)
        got = Compiled.of(win.lin, phi).free_of_u
        insts = [win.lin.instance(p, t) for p, ts in read_times(phi).items() for t in ts]
        want = all(i is not None and not any(i[1]) for i in insts)
        has_until = "U[" in str(phi)
        if has_until:
            assert not got or want, phi  # an uncompiled node: conservatively False
        else:
            assert got == want, phi
        seen.add(got)
    assert seen == {True, False}
