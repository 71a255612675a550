"""The time indices a formula reads (issue 19): the horizon check accepts exactly the formulas
whose reads fit in the run, and a valid problem never crashes the solver.

Oracle: the robustness semantics by the definitions (``synth.reference.robustness_naive``) run
on a trace that records every index it is asked for -- the set of reads the semantics really
makes, by brute force -- against ``synth.stl.read_times`` / ``last_reads`` and against what
``synth.Problem`` accepts.
"""

from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import synth
from synth.errors import ProblemError
from synth.reference import robustness_naive
from synth.stl import F, G, U, last_reads, neg, pred, read_times
from synth.systems import LinearSystem

SYS = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])


class _Recording:
    """A signal that answers 1/2 at every index and records which indices were read."""

    def __init__(self, name: str, seen: dict):
        self.name, self.seen = name, seen

    def __len__(self) -> int:
        return 10**6

    def __getitem__(self, t: int):
        self.seen.setdefault(self.name, set()).add(t)
        return Fraction(1, 2)


def brute_reads(phi) -> dict[str, set[int]]:
    seen: dict[str, set[int]] = {}
    robustness_naive(phi, {n: _Recording(n, seen) for n in ("x", "u", "w")}, 0)
    return seen


def formulas():
    preds = st.builds(lambda n, op, k: pred({n: 1}, op, k), st.sampled_from(["x", "u", "w"]),
                      st.sampled_from([">=", "<="]), st.integers(-2, 2))
    iv = st.tuples(st.integers(0, 3), st.integers(0, 3)).map(sorted)

    def extend(inner):
        return st.one_of(
            st.builds(lambda f, i: G(i[0], i[1], f), inner, iv),
            st.builds(lambda f, i: F(i[0], i[1], f), inner, iv),
            st.builds(lambda f, g, i: U(i[0], i[1], f, g), inner, inner, iv),
            st.builds(lambda f, g: f & g, inner, inner),
            st.builds(lambda f, g: f | g, inner, inner),
            st.builds(neg, inner))

    return st.recursive(preds, extend, max_leaves=4)


def until_shaped():
    """``(G[a,b](p)) U[c,d] (q)``: the issue's shape, ``(G[2,3](u >= -3/4)) U[2,2] (...)``."""
    p = st.builds(lambda n, k: pred({n: 1}, ">=", k), st.sampled_from(["x", "u", "w"]),
                  st.fractions(-1, 1, max_denominator=4))
    iv = st.tuples(st.integers(0, 3), st.integers(0, 3)).map(sorted)
    return st.builds(lambda a, f, i, g: U(i[0], i[1], G(a[0], a[1], f), g), iv, p, iv,
                     st.one_of(p, st.builds(lambda f, a: F(a[0], a[1], f), p, iv)))


def needed_horizon(reads: dict[str, set[int]]) -> int:
    """The least H whose run holds every read: states at 0..H, inputs/disturbances 0..H-1."""
    need = 0
    for n, ts in reads.items():
        need = max(need, max(ts) + (0 if n == "x" else 1))
    return max(need, 1)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(phi=formulas())
def test_read_times_are_the_reads_the_semantics_makes(phi):
    seen = brute_reads(phi)
    claimed: dict[str, set[int]] = {}
    for p, ts in read_times(phi).items():
        for n in p.signals:
            claimed.setdefault(n, set()).update(ts)
    assert seen == {n: ts for n, ts in claimed.items() if ts}, str(phi)
    last = {}
    for p, t in last_reads(phi).items():
        for n in p.signals:
            last[n] = max(last.get(n, t), t)
    assert {n: max(ts) for n, ts in seen.items()} == last, str(phi)


def _problem(phi, H):
    return synth.Problem(system=SYS, x0=[0], bounds={"u": [-1, 1], "w": [-1, 1]},
                         formula=phi, horizon=H, eps=Fraction(1, 10))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(phi=formulas())
def test_the_horizon_check_accepts_exactly_the_formulas_that_fit(phi):
    H = needed_horizon(brute_reads(phi))
    _problem(phi, H)  # fits: accepted (the issue: 5 of 700 random games were refused)
    if H > 1:
        with pytest.raises(ProblemError, match="past the horizon|beyond the horizon|reach"):
            _problem(phi, H - 1)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(phi=until_shaped(), game=st.sampled_from(["dominant", "env-dominant"]))
def test_until_shaped_problems_solve_without_crashing(phi, game):
    H = needed_horizon(brute_reads(phi))
    problem = _problem(phi, H)
    res = synth.solve(problem, game=game, timeout_s=2.0)
    assert res.verdict in ("dominant", "none", "unknown", "env-dominant")
    if res.verdict == "dominant" and game == "dominant":
        assert synth.verify(problem, res.controls_exact)


def test_the_issues_until():
    # (G[2,3](u >= -3/4)) U[2,2] (x >= -1) reads x at 2 (rhs) and u at 2..4 (the lhs at
    # steps 0, 1 only: U[2,2] never reads its lhs at step 2), so H = 5 holds it (issue 19
    # reported an IndexError from the exact robustness here; stl.horizon said 5)
    phi = synth.parse("(G[2,3](u >= -3/4)) U[2,2] (x >= -1)")
    reads = brute_reads(phi)
    assert reads == {"u": {2, 3, 4}, "x": {2}}
    assert needed_horizon(reads) == 5 and synth.horizon(phi) == 4
    problem = _problem(phi, 5)
    res = synth.solve(problem, timeout_s=5.0)
    assert res.verdict == "dominant"  # u = 1, 1 then >= -3/4: x_2 >= 0 > -1 against any w
    assert synth.verify(problem, res.controls_exact)
