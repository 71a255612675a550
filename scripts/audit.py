"""Re-check every certified step of a recorded run, independently (``rhsim audit RUN_DIR``,
:mod:`scripts.cli.audit`).

The audit trusts nothing the run concluded. From ``summary.json`` it rebuilds the scenario
(its model and spec); from ``trajectory.csv`` the executed states and inputs; from
``certificates.jsonl`` each step's window and plan. For every step the run counted as
certified it checks that

1. the window is the run's: its start state is the recorded state ``hp`` steps back, its past
   inputs are the recorded ones, and its past disturbances reproduce the recorded states
   through the model (to the loop's tolerance);
2. the certificate covers what was executed: the plan's first input is exactly the recorded
   applied input (a float, compared as the binary number it is), the past rows are the past
   inputs and the look-ahead rows the spec's tail;
3. the proof holds: :func:`synth.exact.certify` (exact Z3 checks that share no encoding
   with the search) accepts the plan on the window rebuilt by
   :func:`mpc.loop.window_problem` and shows the window's assumption can hold (the
   certificate is not vacuous). Reactive steps re-check their affine causal strategy with
   :func:`synth.exact.certify_affine` (u in U and the window's formula for every
   disturbance sequence, the assumption satisfiable), after checking that its move at the
   first planned step, given the recorded past disturbances, is exactly the applied input.

It prints the counts per verdict and exits 1 when any certified step fails, 0 otherwise
(2 on unreadable input). Fallback steps are uncertified by definition and only counted.
"""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from mpc.loop import CERTIFIED, MODEL_TOL, window_problem
from synth.errors import ProblemError, SolverTimeout
from synth.exact import certify


@dataclass
class AuditReport:
    """Per-verdict counts of passed and failed certified steps, and the failures' reasons."""

    passed: Counter = field(default_factory=Counter)
    failed: Counter = field(default_factory=Counter)
    uncertified: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed

    def lines(self) -> list[str]:
        out = []
        for v in sorted(set(self.passed) | set(self.failed)):
            out.append(f"  {v}: {self.passed[v]} re-verified, {self.failed[v]} failed")
        for v, n in sorted(self.uncertified.items()):
            out.append(f"  {v}: {n} uncertified (nothing to check)")
        out += [f"  FAILED {f}" for f in self.failures[:20]]
        if len(self.failures) > 20:
            out.append(f"  ... and {len(self.failures) - 20} more failures")
        return out


def _load(run_dir: Path):
    if not run_dir.is_dir():
        raise ProblemError(f"{run_dir} is not a directory (expected a run directory written by "
                           "`rhsim run`)")
    paths = {n: run_dir / n for n in ("summary.json", "trajectory.csv", "certificates.jsonl")}
    uncertified = _uncertified_run(paths["summary.json"])
    for name, p in paths.items():
        if uncertified and name == "certificates.jsonl":
            continue
        if not p.is_file():
            raise ProblemError(f"{p} not found: an auditable run directory has summary.json, "
                               "trajectory.csv and certificates.jsonl (written by `rhsim run` "
                               "with the rhc controller)")
    try:
        summary = json.loads(paths["summary.json"].read_text(encoding="utf-8"))
        with paths["trajectory.csv"].open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        certs = None if uncertified else [
            json.loads(line) for line in
            paths["certificates.jsonl"].read_text(encoding="utf-8").splitlines() if line]
    except (json.JSONDecodeError, UnicodeDecodeError, csv.Error) as exc:
        raise ProblemError(f"{run_dir}: unreadable run files: {exc}") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("config"), dict):
        raise ProblemError(f"{paths['summary.json']}: expected a JSON object with a 'config' "
                           "table")
    return summary, rows, certs


def _uncertified_run(summary_path: Path) -> bool:
    """A run whose controller certifies nothing (idm or the user's own): its summary says
    ``"certified": false`` or names another controller than rhc."""
    try:
        s = json.loads(summary_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return False  # reported by _load
    if not isinstance(s, dict):
        return False
    return s.get("certified") is False or s.get("controller", "rhc") != "rhc"


def _scenario(config: dict):
    from scenarios.library import Scenario
    from scenarios.settings import FLAT

    unknown = sorted(set(config) - {"name", *FLAT})
    if unknown:
        raise ProblemError(f"summary.json config has unknown setting(s) {', '.join(unknown)}")
    try:
        return Scenario.from_dict(config)
    except TypeError as exc:
        raise ProblemError(f"summary.json config is not a scenario: {exc}") from None


def audit_run(run_dir: str | Path) -> AuditReport:
    """Audit the run in ``run_dir`` (see the module docstring)."""
    run_dir = Path(run_dir)
    summary, rows, certs = _load(run_dir)
    sc = _scenario(summary["config"])
    if certs is None:  # idm or a user controller: every step is uncertified
        report = AuditReport()
        for r in rows:
            if r.get("u", "") != "":
                report.uncertified[r.get("verdict") or "?"] += 1
        return report
    spec, system = sc.spec(), sc.system()
    H = sc.horizon
    M = spec.lookahead(system)
    try:
        states = np.array([[float(r[c]) for c in ("gap", "v", "vl")] for r in rows])
        us = [float(r["u"]) for r in rows if r["u"] != ""]
        verdicts = [r["verdict"] for r in rows if r["u"] != ""]
    except (KeyError, ValueError) as exc:
        raise ProblemError(f"{run_dir / 'trajectory.csv'}: malformed row: {exc}") from None
    report = AuditReport()
    if len(certs) != len(us):
        report.failures.append(f"certificates.jsonl has {len(certs)} steps, trajectory.csv "
                               f"{len(us)}")
        report.failed["run"] += 1
    tail = [tuple(Fraction(float(v)) for v in spec.tail)] * M if M else []
    for k, (rec, u, verdict) in enumerate(zip(certs, us, verdicts, strict=False)):
        if rec.get("verdict") != verdict or rec.get("k") != k:
            report.failed[verdict] += 1
            report.failures.append(f"step {k}: the record says {rec.get('verdict')!r} at step "
                                   f"{rec.get('k')}, the trajectory {verdict!r}")
            continue
        if verdict not in CERTIFIED:
            report.uncertified[verdict] += 1
            continue
        why = _check_step(k, rec.get("certificate"), u, states, us, system, spec, H, sc, tail)
        if why is None:
            report.passed[verdict] += 1
        else:
            report.failed[verdict] += 1
            report.failures.append(f"step {k} ({verdict}): {why}")
    return report


def _check_step(k, cert, u, states, us, system, spec, H, sc, tail) -> str | None:
    """``None`` when step ``k``'s certificate holds, else why not."""
    if not isinstance(cert, dict):
        return "no certificate recorded"
    try:
        x_start = np.array(cert["x_start"], float)
        past_u = np.array(cert["past_u"], float).reshape(-1, system.n_u)
        past_w = np.array(cert["past_w"], float).reshape(-1, system.n_w)
    except (KeyError, TypeError, ValueError) as exc:
        return f"malformed window: {exc}"
    hp = len(past_u)
    if hp > k or not np.array_equal(x_start, states[k - hp]):
        return f"the window starts at {x_start.tolist()}, not at the recorded state {k - hp}"
    if not np.array_equal(past_u[:, 0], np.array(us[k - hp:k])):
        return "the window's past inputs are not the executed ones"
    x = x_start
    for t in range(hp):
        x = system.A @ x + system.B @ past_u[t] + system.C @ past_w[t] + system.c
        if np.max(np.abs(x - states[k - hp + t + 1])) > MODEL_TOL * (1 + np.max(np.abs(x))):
            return f"the window's past disturbances do not reproduce recorded state {k-hp+t+1}"
    problem = window_problem(system, spec, H, sc.eps, x_start, past_u, past_w)
    assumption = spec.window_assumption(system, hp, H)
    if cert.get("strategy") is not None:
        return _check_strategy(cert["strategy"], problem, assumption, u, past_w)
    try:
        controls = [tuple(Fraction(v) for v in row) for row in cert["controls"]]
    except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
        return f"malformed plan: {exc}"
    if len(controls) != problem.horizon:
        return f"the plan has {len(controls)} rows, the window {problem.horizon}"
    if controls[:hp] != [tuple(Fraction(v) for v in r) for r in past_u]:
        return "the plan's past rows are not the executed inputs"
    if controls[hp][0] != Fraction(u):
        return (f"the applied input {u!r} is not the certified first input "
                f"{controls[hp][0]} (exactly)")
    if tail and controls[hp + H:] != tail:
        return "the plan's look-ahead is not the spec's tail"
    return _proof(lambda: certify(problem, controls, assumption),
                  "synth.exact.verify refutes the plan")


def _proof(check, refuted: str) -> str | None:
    """``None`` when the exact check ``check() -> (won, assumption satisfiable)`` holds and is
    not vacuous, else why not (``refuted`` when it does not win)."""
    try:
        won, sat = check()
    except SolverTimeout as exc:
        return f"undecided: {exc}"
    if not won:
        return refuted
    if sat is False:
        return "vacuous: the window's assumption cannot hold"
    return None


def _check_strategy(data, problem, assumption, u, past_w) -> str | None:
    """A reactive step: the affine causal strategy's move at the first planned step (the
    past disturbances known) is the applied float, and synth.exact.certify_affine proves it
    over the window (u in U and phi for every w, the assumption satisfiable)."""
    from synth.exact import certify_affine

    hp = len(past_w)
    try:
        v = [[Fraction(c) for c in row] for row in data["v"]]
        K = [[[Fraction(g) for g in r] for r in Kk] for Kk in data["K"]]
        w_seen = [Fraction(float(c)) for row in past_w for c in row]
        move = [v[hp][i] + sum((g * c for g, c in zip(K[hp][i], w_seen, strict=True)),
                               Fraction(0)) for i in range(len(v[hp]))]
    except (KeyError, TypeError, ValueError, ZeroDivisionError, IndexError) as exc:
        return f"malformed strategy: {exc!r}"
    if move[0] != Fraction(u):
        return (f"the applied input {u!r} is not the strategy's first move {move[0]} "
                "(exactly)")
    try:
        return _proof(lambda: certify_affine(problem, v, K, assumption),
                      "synth.exact.certify_affine refutes the strategy")
    except ProblemError as exc:
        return f"malformed strategy: {exc}"
