"""``rhsim audit`` for a lane-change run (:mod:`scenarios.lanechange`): re-check it from its
files alone, as :mod:`scripts.audit` does for the gap scenarios.

The scenario is rebuilt from ``summary.json``'s ``config`` (its model, error box, sets and
spec); then:

1. **Every transition against the model and the error box.** For each recorded step, in
   exact rationals from the floats' binary values, the residual ``r = x_{k+1} - A x_k -
   B u_k - C_a1 a1_k`` must be the error columns' image of one ``(ex, ey, epsi)`` in the box
   of :func:`scenarios.lateral.mismatch_bound` (``r_gap = r_s1 = -ex``, ``r_y = ey``,
   ``r_psi = epsi``; every other row 0), each to :data:`TOL` ``(1 + |x_{k+1}|)`` -- the
   simulator's step was one of the model's, the claim the certificates rest on; ``u_k`` in
   U and ``a1_k`` in car 1's bounds. A step must start in the bound's set ``S``; a baseline's
   (IDM+MOBIL) steps outside it are counted, not bounded. The last step of a run that
   collided is exempt (crash dynamics).
2. **The certificates**: one record per step with its verdict and applied ``(a, delta)``;
   a certified step's window starts at the recorded state with the executed past, its first
   planned input is exactly the applied one, and :func:`synth.exact.certify` (or
   :func:`synth.exact.certify_affine` for a reactive step, its move recomputed) proves it on
   the window rebuilt by :func:`mpc.spec.window_problem`, not vacuously. As in
   :mod:`scripts.audit` (its :func:`~scripts.audit._covered`, reused: passed in): the window's
   assumption must admit a disturbance ball of radius ``ASSUME_WIDTH``
   (:func:`synth.admitted.admits_ball`, not nearly vacuous), and the record's
   ``assumption_held`` must be the exact answer for the executed disturbance (the loop's
   estimator replayed on the recorded floats, :func:`synth.admitted.admits_prefix`); the
   steps it is false for, and recorded states that break car 1's speed assumption, are
   stated (``NOT COVERED``), not failed. A fallback step's input must be exactly the safe
   action at the recorded state, and its record says no ``assumption_held`` (null).
3. **The outcome, re-derived**: the robustness of ``phi`` per step and overall, ``satisfied``,
   ``lane_changed``, ``lane_change_time``, ``final_lane``, the verdict counts, the
   certified steps and ``assumption_broken_steps`` (the certified steps whose records say
   ``assumption_held`` false) must equal ``summary.json``'s.
"""

from __future__ import annotations

import csv
import json
from fractions import Fraction
from pathlib import Path

import numpy as np

from synth.errors import ProblemError

TOL = Fraction(1, 10**9)


def audit_lane_change(run_dir: Path, summary: dict, report, proof, parse_rational,
                      check_tree, coverage):
    """Audit the lane-change run in ``run_dir`` into ``report`` (a
    :class:`scripts.audit.AuditReport`), with :mod:`scripts.audit`'s exact-proof check
    ``proof``, its rational reader and its path-by-path tree check and tree reader
    ``check_tree = (check, read)``, and its coverage checks ``coverage = (inferred, covered,
    say_broken, assumption_on_trace)`` (:func:`scripts.audit._inferred`, ``_covered``,
    ``say_broken``, ``assumption_on_trace``: the estimator replay, the width and
    ``assumption_held`` of a certified step, the NOT COVERED lines) -- passed in: this module
    does not import it back."""
    from mpc.records import CERTIFIED
    from scenarios.lanechange import LaneChange, LaneChangeResult, robustness_per_step

    assumption_on_trace = coverage[3]

    run_dir = Path(run_dir)
    cfg = dict(summary["config"])
    try:
        sc = LaneChange(**cfg)
    except TypeError as exc:
        raise ProblemError(f"config is not a lane-change scenario's: {exc}",
                           str(run_dir / "summary.json")) from None
    states, u, w, verdicts = _read(run_dir / "trajectory.csv")
    baseline = bool(verdicts) and verdicts[0] == "idm"
    outside = _transitions(report, sc, states, u, w, bool(summary.get("collided")), baseline)
    if outside:
        report.checked.append(f"{outside} step(s) of the baseline started outside the model's "
                              "set S: their transitions are not bounded by the model")
    certs = []
    if not baseline:
        certs = [json.loads(line) for line in
                 (run_dir / "certificates.jsonl").read_text().splitlines() if line.strip()]
        _certificates(report, sc, states, u, certs, verdicts, CERTIFIED, proof,
                      parse_rational, check_tree, coverage[:3])
        if len(u):
            assume = sc.spec().assume
            assumption_on_trace(report, assume, robustness_per_step(sc, states, u, w, assume),
                                states)
    else:
        report.uncertified["idm"] += len(u)
    rho = np.minimum.accumulate(robustness_per_step(sc, states, u, w))[1:] if len(u) else []
    res = LaneChangeResult(sc, int(summary["seed"]), summary["controller"],
                           summary["adversary"], states, u, w, verdicts, np.zeros(len(u)),
                           np.zeros(len(u)), np.asarray(rho), bool(summary.get("collided")))
    got = res.summary()
    for key in ("robustness", "satisfied", "lane_changed", "lane_change_time", "final_lane",
                "lane_changed_in_time", "steps"):
        if got[key] != summary.get(key):
            report.fail(f"summary.json's {key} is {summary.get(key)!r}, re-derived {got[key]!r}")
    broken = [k for k, r in enumerate(certs) if r.get("assumption_held") is False]
    if summary.get("assumption_broken_steps", "(missing)") != broken:
        report.fail(f"summary.json's assumption_broken_steps is "
                    f"{summary.get('assumption_broken_steps', '(missing)')!r}, the records "
                    f"give {broken!r}")
    counts = {v: verdicts.count(v) for v in set(verdicts)}
    if {k: n for k, n in summary.get("verdicts", {}).items() if n} != counts:
        report.fail(f"summary.json's verdicts {summary.get('verdicts')} are not the trajectory's "
                    f"{counts}")
    report.checked += [f"{len(u) - outside} transitions against the model and its error box",
                       "every certified step's proof (synth.exact)",
                       "the outcome re-derived (robustness, lane_changed, verdicts)"]
    return report


def _read(path: Path):
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    from scenarios.lateral import STATES

    states = np.array([[float(r[c]) for c in STATES] for r in rows])
    steps = rows[:-1]
    u = np.array([[float(r["u"]), float(r["delta"])] for r in steps]).reshape(-1, 2)
    w = np.array([float(r["w"]) for r in steps])
    return states, u, w, [r["verdict"] for r in steps]


def _in_set(sc, x, u) -> bool:
    return (abs(x[1] - sc.v_hat) <= sc.dv and abs(x[4]) <= sc.psi_max
            and sc.a_min <= u[0] <= sc.a_max and abs(u[1]) <= sc.delta_max)


def _transitions(report, sc, states, u, w, collided: bool, baseline: bool) -> int:
    """Check the transitions (module docstring, 1); returns how many started outside ``S``
    (a baseline's steps there are not bounded by the model; a certified run's fail)."""
    from synth.exact import exact_value

    sysm = sc.system()
    A, B, C = sysm.A_exact, sysm.B_exact, sysm.C_exact
    box = sc.bound()
    D = Fraction(sc.delta_max)
    outside = 0
    for k in range(len(u)):
        if collided and k == len(u) - 1:
            continue
        if not _in_set(sc, states[k], u[k]):  # the bound covers S only
            outside += 1
            if not baseline:
                report.fail(f"step {k}: the state or input left the model's set S "
                            "(|v - v_hat| <= dv, |psi| <= psi_max, u in U)", "run")
            continue
        x = [exact_value(float(c)) for c in states[k]]
        xn = [exact_value(float(c)) for c in states[k + 1]]
        uk = [exact_value(float(c)) for c in u[k]]
        a1 = exact_value(float(w[k]))
        scale = TOL * (1 + max(abs(c) for c in xn))
        r = [xn[i] - sum(A[i][j] * x[j] for j in range(7)) - B[i][0] * uk[0] - B[i][1] * uk[1]
             - C[i][0] * a1 for i in range(7)]
        ex, ey, ep = -r[0], r[3], r[4]
        bad = []
        if abs(r[5] + ex) > scale:
            bad.append("gap and s1 residuals differ (one ex)")
        if any(abs(r[i]) > scale for i in (1, 2, 6)):
            bad.append("a speed row is off")
        if not (box.ex_min - scale <= ex <= scale):
            bad.append(f"ex = {float(ex):.3g} outside [{float(box.ex_min):.3g}, 0]")
        if abs(ey) > box.ey + scale:
            bad.append(f"ey = {float(ey):.3g} outside +-{float(box.ey):.3g}")
        if abs(ep) > box.epsi + scale:
            bad.append(f"epsi = {float(ep):.3g} outside +-{float(box.epsi):.3g}")
        if not (Fraction(sc.a_min) <= uk[0] <= Fraction(sc.a_max) and abs(uk[1]) <= D):
            bad.append("u outside U")
        if not Fraction(sc.a1_min) <= a1 <= Fraction(sc.a1_max):
            bad.append("a1 outside its bounds")
        if bad:
            report.fail(f"step {k}->{k + 1}: " + "; ".join(bad), "run")
    return outside


def _certificates(report, sc, states, u, certs, verdicts, certified, _proof,
                  parse_rational, check_tree, coverage) -> None:
    from mpc.plans import Plans
    from mpc.spec import window_problem
    from synth.exact import certify, certify_affine, exact_value

    spec, system = sc.spec(), sc.system()
    plans = Plans(system, spec)
    _inferred, _covered, say_broken = coverage
    seen = _inferred(system, spec, states, u)  # what the loop's estimator read, step by step
    broken = []
    if len(certs) != len(u):
        report.fail(f"certificates.jsonl has {len(certs)} steps, trajectory.csv {len(u)}", "run")
    for k, (rec, verdict) in enumerate(zip(certs, verdicts, strict=False)):
        applied = [float(c) for c in u[k]]
        if rec.get("k") != k or rec.get("verdict") != verdict or rec.get("u") != applied:
            report.fail(f"step {k}: the record ({rec.get('k')}, {rec.get('verdict')}, "
                        f"{rec.get('u')}) is not trajectory.csv's ({k}, {verdict}, {applied})",
                        verdict)
            continue
        cert = rec.get("certificate")
        if verdict not in certified:
            safe = [float(c) for c in plans.safe_action(states[k])]
            if cert is not None or applied != safe:
                report.fail(f"step {k} (fallback): not the safe action {safe} without a "
                            "certificate", verdict)
            elif rec.get("assumption_held") is not None:
                report.fail(f"step {k} (fallback): the record says assumption_held "
                            f"{rec.get('assumption_held')!r}, but an uncertified step assumed "
                            "nothing", verdict)
            else:
                report.uncertified[verdict] += 1
            continue
        if not isinstance(cert, dict):
            report.fail(f"step {k} ({verdict}): no certificate", verdict)
            continue
        x_start = np.array(cert["x_start"], float)
        past_u = np.array(cert["past_u"], float).reshape(-1, 2)
        past_w = np.array(cert["past_w"], float).reshape(-1, system.n_w)
        hp = len(past_u)
        if hp > k or not np.array_equal(x_start, states[k - hp]) or \
                not np.array_equal(past_u, u[k - hp:k]):
            report.fail(f"step {k} ({verdict}): the window is not the recorded run's", verdict)
            continue
        problem = window_problem(system, spec, sc.horizon, sc.eps, x_start, past_u, past_w)
        assumption = spec.window_assumption(system, hp, sc.horizon)
        first = [exact_value(c) for c in applied]
        strategy, depth = cert.get("strategy"), cert.get("depth")
        if (strategy is not None) != (verdict == "reactive"):
            why = "a reactive step's certificate is a strategy, a dominant or shifted step's a plan"
        elif isinstance(strategy, dict) and "tree" in strategy:  # a tree of affine nodes
            from mpc.strategy import tree_move

            check, read = check_tree
            why = check(strategy, depth, problem, assumption, applied[0], past_w,
                        f"certificates.jsonl line {k + 1}", cert.get("assumption_satisfiable"))
            if why is None:  # the check compared the first input; the steering too
                move = tree_move(read(strategy["tree"], problem.horizon, ""), past_w)
                if list(move) != first:
                    why = "the tree's first move is not the applied input"
        elif strategy is not None and depth != 0:
            why = f"the record says depth {depth!r}, an affine strategy has depth 0"
        elif strategy is None and depth is not None:
            why = f"the record says depth {depth!r}, a plan has none (null)"
        elif cert.get("strategy") is not None:
            data = cert["strategy"]
            v = [[parse_rational(c, "strategy v") for c in row] for row in data["v"]]
            K = [[[parse_rational(g, "strategy K") for g in r] for r in Kk] for Kk in data["K"]]
            past = [exact_value(float(c)) for row in past_w for c in row]
            move = [v[hp][i] + sum((g * c for g, c in zip(K[hp][i], past, strict=True)),
                                   Fraction(0)) for i in range(2)]
            why = "the strategy's move is not the applied input" if move != first else \
                _proof(lambda p=problem, v=v, K=K, a=assumption: certify_affine(p, v, K, a),
                       "synth.exact.certify_affine refutes the strategy",
                       cert.get("assumption_satisfiable"))
        else:
            controls = [tuple(parse_rational(c, "controls") for c in row)
                        for row in cert["controls"]]
            why = "the plan's first input is not the applied one" if \
                list(controls[hp]) != first else \
                _proof(lambda p=problem, c=controls, a=assumption: certify(p, c, a),
                       "synth.exact.certify refutes the plan",
                       cert.get("assumption_satisfiable"))
        if why is None:  # the proof holds: not nearly vacuous, and assumption_held exact
            why, held = _covered(k, rec, cert, system, spec, sc.horizon, sc, seen)
            broken += [k] if held is False else []
        if why is None:
            report.passed[verdict] += 1
        else:
            report.fail(f"step {k} ({verdict}): {why}", verdict)
    say_broken(report, broken)
