"""Optimal eps-CEGIS for affine causal strategies and trees of affine nodes (issue 18;
synth.solvers.affine with an objective) and the LP fast path (synth.linear.robust_affine),
against an independent exact optimum: Z3's Optimize over the strategy's parameters with the
robustness rows imposed at every vertex of W^H (for fixed parameters each row is affine in
w, so its minimum over the box is at a vertex), written out by hand for the pursuit game."""

from __future__ import annotations

import itertools
from fractions import Fraction as Fr

import pytest
import z3

from synth.exact import verify_affine, verify_affine_tree
from synth.linear import certify_linear_affine, robust_affine
from synth.problem import Problem
from synth.solvers.affine import AffineOptions, solve_affine, solve_affine_tree
from synth.solvers.registry import get
from synth.systems import Box, LinearSystem

EPS = Fr(1, 40)
LP_TOL = Fr(1, 10**5)  # the LP path's cost gap: HiGHS's tolerances and its 1e-6 slack


def pursuit(H, r, c, objective, *, eps=EPS, u_hi=1) -> Problem:
    """x' = x + u, y' = y + w, |u| <= u_hi, |w| <= r, keep |x - y| <= c at steps 2..H."""
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    return Problem(sysm, (0, 0), {"u": Box(-u_hi, u_hi), "w": Box(-r, r)},
                   f"G[2,{H}](x - y <= {c} & y - x <= {c})", H, eps=eps,
                   objective=objective)


def oracle(H, r, c, target, weight, margin, u_hi=1):
    """The least nominal cost ``sum_k |x_{k+1} - target| + weight |u_k|`` (w = 0) of an
    affine strategy whose rows are >= margin at every vertex of W^H, exactly (Z3 Optimize);
    None when no strategy has that margin."""
    opt = z3.Optimize()
    v = [z3.Real(f"v{t}") for t in range(H)]
    K = [[z3.Real(f"k{t}_{j}") for j in range(t)] for t in range(H)]
    for w in itertools.product((-r, r), repeat=H):
        u = [v[t] + sum((K[t][j] * w[j] for j in range(t)), z3.RealVal(0)) for t in range(H)]
        for t in range(H):
            opt.add(u[t] <= u_hi, u[t] >= -u_hi)
        for k in range(2, H + 1):
            e = sum(u[:k], z3.RealVal(0)) - sum(w[:k])
            opt.add(c - e >= margin, c + e >= margin)
    cost = z3.RealVal(0)
    for k in range(H):
        a, b = z3.Real(f"a{k}"), z3.Real(f"b{k}")
        x = sum(v[:k + 1], z3.RealVal(0))
        opt.add(a >= x - target, a >= target - x, b >= v[k], b >= -v[k])
        cost = cost + a + weight * b
    h = opt.minimize(cost)
    if opt.check() != z3.sat:
        return None
    val = opt.lower(h)
    return Fr(val.numerator_as_long(), val.denominator_as_long())


def text(target, weight):
    return f"abs(x - {target}) + {weight}*abs(u)"


# (H, r, c, target, weight): the margin binds at the optimum (OPT_0 < OPT_eps) in all but
# the last, where OPT_0 = OPT_eps and the cost gap must be exactly 0
CASES = [(2, Fr(1, 2), Fr(3, 4), Fr(1, 2), Fr(1, 10)),
         (3, Fr(1, 2), Fr(3, 4), Fr(1, 2), Fr(1, 10)),
         (3, Fr(1, 2), Fr(3, 4), Fr(2), Fr(1, 10)),
         (3, Fr(1, 4), Fr(1, 2), Fr(-3, 2), Fr(1, 5)),
         (4, Fr(1, 2), Fr(3, 4), Fr(1, 3), Fr(1, 10)),
         (3, Fr(1, 2), Fr(3, 2), Fr(1, 2), Fr(1, 10))]


@pytest.mark.parametrize("H, r, c, target, weight", CASES)
def test_optimal_cegis_matches_the_exact_optimum(H, r, c, target, weight):
    p = pursuit(H, r, c, text(target, weight))
    res = solve_affine(p, timeout_s=60, lp=False)
    assert res.found and res.verified, res.reason
    assert verify_affine(p, res.v, res.K)  # sound: wins against every w
    assert res.oracle_calls <= res.oracle_call_bound
    opt_eps, opt_0 = oracle(H, r, c, target, weight, EPS), oracle(H, r, c, target, weight, 0)
    # the claim: no worse than the best strategy of margin eps; a winner, so no better than
    # the best strategy of margin 0
    assert opt_0 <= res.objective <= opt_eps
    assert res.objective == p.objective.evaluate(p, [[x] for x in _nominal_u(res)])
    assert Fr(res.to_json()["objective"]) == res.objective  # exact, as a rational string
    if opt_0 == opt_eps:  # the margin does not bind: the gap to the optimum is exactly 0
        assert res.objective == opt_eps


def _nominal_u(res):
    return [res.v[t][0] for t in range(res.horizon)]  # w = 0: the nominal inputs are v


@pytest.mark.parametrize("H, r, c, target, weight", CASES)
def test_lp_path_matches_the_exact_optimum_and_is_certified(H, r, c, target, weight):
    p = pursuit(H, r, c, text(target, weight))
    v, K = robust_affine(p, EPS)
    assert certify_linear_affine(p, v, K) == (True, None)
    assert verify_affine(p, v, K)  # Z3's exact check agrees
    opt_eps = oracle(H, r, c, target, weight, EPS)
    cost = p.objective.evaluate(p, v)
    assert abs(cost - opt_eps) <= LP_TOL, (float(cost), float(opt_eps))
    res = solve_affine(p, timeout_s=60)  # the solver's fast path: the same LP, certified
    assert res.found and abs(res.objective - opt_eps) <= LP_TOL
    assert verify_affine(p, res.v, res.K)


def test_none_stays_eps_complete_with_an_objective():
    # c < r: the error at step 2 holds -w_1, which no causal input can cancel
    p = pursuit(2, Fr(1, 2), Fr(1, 4), text(0, 1))
    assert oracle(2, Fr(1, 2), Fr(1, 4), 0, 1, EPS) is None
    assert robust_affine(p, EPS) is None  # the LP is infeasible
    for lp in (True, False):
        res = solve_affine(p, timeout_s=60, lp=lp)
        assert res.verdict == "none", res.reason
        assert res.objective is None and res.oracle_calls <= res.oracle_call_bound


def test_a_winning_hint_is_only_an_incumbent():
    H, r, c, target, weight = 3, Fr(1, 2), Fr(3, 4), Fr(1, 2), Fr(1, 10)
    p = pursuit(H, r, c, text(target, weight))
    follow = ([[Fr(0)], [Fr(0)], [Fr(0)]], [[[]], [[Fr(1)]], [[Fr(0), Fr(1)]]])  # u_k = w_{k-1}
    assert verify_affine(p, *follow)
    res = solve_affine(p, timeout_s=60, lp=False, hints=[follow])
    opt = oracle(H, r, c, target, weight, EPS)
    assert res.objective == opt < p.objective.evaluate(p, [[Fr(0)]] * H)
    # a hint that is itself optimal is returned (no cheaper candidate exists)
    best = solve_affine(p, timeout_s=60, lp=False)
    again = solve_affine(p, timeout_s=60, lp=False, hints=[(best.v, best.K)])
    assert again.objective == best.objective and verify_affine(p, again.v, again.K)
    assert again.oracle_calls <= again.oracle_call_bound


def test_without_an_objective_the_first_winning_hint_is_returned():
    p = pursuit(3, Fr(1, 2), Fr(3, 4), None)
    follow = ([[Fr(0)], [Fr(0)], [Fr(0)]], [[[]], [[Fr(1)]], [[Fr(0), Fr(1)]]])
    res = solve_affine(p, timeout_s=60, hints=[follow], open_loop_stage=False)
    assert [list(r) for r in res.v] == follow[0]
    assert [[list(g) for g in Kt] for Kt in res.K] == follow[1]
    assert res.objective is None


def tree_oracle(r, c, target, weight, margin):
    """H = 2, depth 1 (w_0 split at 0): u_0 = v0, u_1 = v1[b] + k[b] w_0 on the half b of
    w_0; the rows at the vertices of each half and the nominal path (w_0 = 0: upper half)."""
    opt = z3.Optimize()
    v0 = z3.Real("v0")
    v1, k = [z3.Real(f"v1_{b}") for b in (0, 1)], [z3.Real(f"k_{b}") for b in (0, 1)]
    opt.add(v0 <= 1, v0 >= -1)
    for b, (lo, hi) in enumerate(((-r, Fr(0)), (Fr(0), r))):
        for w0 in (lo, hi):
            u1 = v1[b] + k[b] * w0
            opt.add(u1 <= 1, u1 >= -1)
            for w1 in (-r, r):
                e = v0 + u1 - w0 - w1
                opt.add(c - e >= margin, c + e >= margin)
    a = [z3.Real(f"a{i}") for i in range(4)]
    x1, x2 = v0, v0 + v1[1]
    opt.add(a[0] >= x1 - target, a[0] >= target - x1, a[1] >= x2 - target,
            a[1] >= target - x2, a[2] >= v0, a[2] >= -v0, a[3] >= v1[1], a[3] >= -v1[1])
    h = opt.minimize(a[0] + a[1] + weight * (a[2] + a[3]))
    assert opt.check() == z3.sat
    val = opt.lower(h)
    return Fr(val.numerator_as_long(), val.denominator_as_long())


def test_optimal_cegis_over_trees_of_affine_nodes():
    r, c, target, weight = Fr(1, 2), Fr(3, 4), Fr(2), Fr(1, 10)
    p = pursuit(2, r, c, text(target, weight))
    res = solve_affine_tree(p, 1, timeout_s=60)
    assert res.found and res.verified and verify_affine_tree(p, res.tree)
    opt_eps, opt_0 = tree_oracle(r, c, target, weight, EPS), tree_oracle(r, c, target, weight, 0)
    assert opt_0 <= res.objective <= opt_eps
    # the tree class contains the affine one: no worse than the affine optimum
    assert res.objective <= solve_affine(p, timeout_s=60, lp=False).objective


def test_registry_passes_hints_and_the_lp_switch():
    p = pursuit(2, Fr(1, 2), Fr(3, 4), text(Fr(1, 2), Fr(1, 10)))
    exact = get("affine").solve(p, options=AffineOptions(lp=False))
    assert exact.objective == oracle(2, Fr(1, 2), Fr(3, 4), Fr(1, 2), Fr(1, 10), EPS)
    with pytest.raises(Exception, match="hint 0"):
        solve_affine(p, hints=[([[1]], [])])


def test_lp_with_an_assumption_that_cuts_the_box():
    """The multipliers of LP duality: with ``A = (y_2 >= -1/4)`` the disturbances range over
    the polygon ``{|w_0|, |w_1| <= 1/2, w_0 + w_1 >= -1/4}``; the LP's optimum must match the
    optimum with the rows imposed at the polygon's five vertices (and u in U at the box's)."""
    r, c, a = Fr(1, 2), Fr(3, 4), Fr(-1, 4)
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    p = Problem(sysm, (0, 0), {"u": Box(-1, 1), "w": Box(-r, r)},
                f"G[2,2](y >= {a}) -> G[2,2](x - y <= {c} & y - x <= {c})", 2, eps=EPS,
                objective="abs(x - 1) + abs(u)")
    v, K = robust_affine(p, EPS)
    assert certify_linear_affine(p, v, K) == (True, None) and verify_affine(p, v, K)
    polygon = [(r, r), (-r, r), (-r, a + r), (a + r, -r), (r, -r)]
    opt = z3.Optimize()
    v0, v1, k = z3.Real("v0"), z3.Real("v1"), z3.Real("k")
    for w0 in (-r, r):
        opt.add(v1 + k * w0 <= 1, v1 + k * w0 >= -1)
    opt.add(v0 <= 1, v0 >= -1)
    for w0, w1 in polygon:
        e = v0 + v1 + k * w0 - w0 - w1
        opt.add(c - e >= EPS, c + e >= EPS)
    t = [z3.Real(f"t{i}") for i in range(4)]
    opt.add(t[0] >= v0 - 1, t[0] >= 1 - v0, t[1] >= v0 + v1 - 1, t[1] >= 1 - v0 - v1,
            t[2] >= v0, t[2] >= -v0, t[3] >= v1, t[3] >= -v1)
    h = opt.minimize(sum(t))
    assert opt.check() == z3.sat
    best = Fr(opt.lower(h).numerator_as_long(), opt.lower(h).denominator_as_long())
    cost = p.objective.evaluate(p, v)
    assert abs(cost - best) <= LP_TOL, (float(cost), float(best))
    # the box alone (no multipliers) is strictly more conservative here
    box_only = pursuit(2, r, c, "abs(x - 1) + abs(u)")
    got = robust_affine(box_only, EPS)
    assert got is None or box_only.objective.evaluate(box_only, got[0]) > best + LP_TOL


def test_lp_kept_across_windows_matches_a_fresh_build(monkeypatch):
    """The LP kept from window to window (``_AffineLP.of``: row bounds and multiplier
    coefficients updated in place, HiGHS warm-started) has a fresh build's optimum while the
    data move the assumption's cut: ``A = G[1,2](y >= -1/4)`` from ``x0 = (y0, y0)`` cuts
    both rows at ``y0 = 0``, only the second at ``y0 = 1/2``, neither at ``y0 = 2``. The LP
    with multipliers carries both rows wherever one is cut, so one such LP serves all the
    cut windows, and the uncut ones too (the same feasible set): one build in all."""
    import synth.linear as lin

    r, c = Fr(1, 2), Fr(3, 4)
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])

    def at(y0):
        return Problem(sysm, (y0, y0), {"u": Box(-1, 1), "w": Box(-r, r)},
                       f"G[1,2](y >= -1/4) -> G[2,2](x - y <= {c} & y - x <= {c})", 2,
                       eps=EPS, objective="abs(x - 1) + abs(u)")

    builds = []
    build = lin._AffineLP.build.__func__
    monkeypatch.setattr(lin._AffineLP, "build", classmethod(
        lambda cls, *a: builds.append(1) or build(cls, *a)))
    lin.forget()
    seq = [Fr(1, 2), Fr(0), Fr(2), Fr(1, 5), Fr(-1, 10), Fr(3, 5)]
    kept = []
    for y0 in seq:
        p = at(y0)
        v, K = robust_affine(p, EPS)
        assert certify_linear_affine(p, v, K) == (True, None) and verify_affine(p, v, K)
        kept.append(p.objective.evaluate(p, v))
    assert len(builds) == 1
    for y0, cost in zip(seq, kept, strict=True):
        lin.forget()
        p = at(y0)
        v, _ = robust_affine(p, EPS)
        assert abs(p.objective.evaluate(p, v) - cost) <= LP_TOL, y0


def alternating(H, r, c, objective) -> Problem:
    """x' = x + u, y' = -y + w: keep |x + y| <= c at 2..H. The worst disturbances alternate
    in sign, so the first counterexamples (corners, impulses) do not settle the search."""
    sysm = LinearSystem([[1, 0], [0, -1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    return Problem(sysm, (0, 0), {"u": Box(-1, 1), "w": Box(-r, r)},
                   f"G[2,{H}](x + y <= {c} & -x - y <= {c})", H, eps=EPS, objective=objective)


def alternating_oracle(H, r, c, target, weight, margin):
    """:func:`oracle` for :func:`alternating` (``y_k = sum_t (-1)^(k-1-t) w_t``)."""
    opt = z3.Optimize()
    v = [z3.Real(f"v{t}") for t in range(H)]
    K = [[z3.Real(f"k{t}_{j}") for j in range(t)] for t in range(H)]
    for w in itertools.product((-r, r), repeat=H):
        u = [v[t] + sum((K[t][j] * w[j] for j in range(t)), z3.RealVal(0)) for t in range(H)]
        for t in range(H):
            opt.add(u[t] <= 1, u[t] >= -1)
        for k in range(2, H + 1):
            e = sum(u[:k], z3.RealVal(0)) + sum((-1) ** (k - 1 - t) * w[t] for t in range(k))
            opt.add(c - e >= margin, c + e >= margin)
    cost = z3.RealVal(0)
    for k in range(H):
        a, b = z3.Real(f"a{k}"), z3.Real(f"b{k}")
        x = sum(v[:k + 1], z3.RealVal(0))
        opt.add(a >= x - target, a >= target - x, b >= v[k], b >= -v[k])
        cost = cost + a + weight * b
    h = opt.minimize(cost)
    assert opt.check() == z3.sat
    val = opt.lower(h)
    return Fr(val.numerator_as_long(), val.denominator_as_long())


@pytest.mark.parametrize("H, r, c, seed", [(4, Fr(1, 2), Fr(3, 2), 0), (5, Fr(1, 4), Fr(1), 2)])
def test_optimal_cegis_over_several_rounds(H, r, c, seed):
    target, weight = Fr(2), Fr(1, 10)
    p = alternating(H, r, c, text(target, weight))
    res = solve_affine(p, timeout_s=60, lp=False, seed=seed)
    assert res.found and verify_affine(p, res.v, res.K)
    assert res.iterations >= 2  # the minimizer was refuted at least once
    assert res.oracle_calls <= res.oracle_call_bound
    opt_eps = alternating_oracle(H, r, c, target, weight, EPS)
    opt_0 = alternating_oracle(H, r, c, target, weight, 0)
    assert opt_0 <= res.objective <= opt_eps
    v, K = robust_affine(p, EPS)
    assert certify_linear_affine(p, v, K) == (True, None)
    assert abs(p.objective.evaluate(p, v) - opt_eps) <= LP_TOL
