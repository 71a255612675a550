"""``rhsim audit``: a recorded run passes, and every tampering of it fails, naming what is
wrong; malformed input is refused with exit status 2 and one line, never a traceback or a
hang.

Oracle: the audit rebuilds each window from the scenario config and the recorded numbers and
checks the plan with synth.exact (which shares no code with the search that produced it),
each transition with the exact model, and the outcome from the recorded states. Each
tampering below edits a copy of a real run *consistently* (the other files agree with the
edit, as a careful forger would make them), so only the audit's own re-derivation can catch
it; the untouched copy passes (the table's first row), so a failure is the edit's.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import threading
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scripts.audit import (
    RUN_FILES,
    TRANSITION_TOL,
    AuditReport,
    _read_trajectory,
    _transitions,
    audit_run,
    parse_float,
    parse_rational,
)
from scripts.cli import main
from synth.errors import ProblemError

# budget=10: every step decided by its oracle-call budget, not the clock (reproducible)
FAST = ["--steps", "8", "--horizon", "5", "--set", "budget=10"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Four short runs recorded once: `rhc` (all dominant, the worst-case lead braking at
    -6 from step 1), `fallback` (an infeasible start: fallback steps, then a collision),
    `reactive` (the platoon, reactive strategies) and `idm` (the baseline, nothing
    certified)."""
    base = tmp_path_factory.mktemp("audit")
    spec = {
        "rhc": ["follow", *FAST, "--seed", "3", "--set", "adversary_start=1"],
        "fallback": ["follow", "--steps", "3", "--horizon", "5", "--set", "gap0=6",
                     "--set", "ego_speed0=30", "--set", "lead_speed0=0"],
        "reactive": ["platoon", "--steps", "3", "--set", "budget=10"],
        "idm": ["follow", "--steps", "6", "--controller", "idm"],
    }
    out = {}
    for name, args in spec.items():
        out[name] = base / name
        assert main(["run", *args, "--out", str(out[name]), "--quiet"]) == 0
    return out


# ============================================================================ editing a run


class Run:
    """A copied run folder, loaded for editing; :meth:`save` writes every file back."""

    def __init__(self, d: Path):
        self.d = d
        self.summary = json.loads((d / "summary.json").read_text())
        self.rows = list(csv.reader((d / "trajectory.csv").open(newline="")))
        p = d / "certificates.jsonl"
        self.certs = [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else None

    def col(self, name: str) -> int:
        return self.rows[0].index(name)

    def get(self, k: int, name: str) -> float:
        return float(self.rows[k + 1][self.col(name)])

    def set(self, k: int, name: str, value) -> None:
        self.rows[k + 1][self.col(name)] = repr(float(value)) if isinstance(
            value, float) else str(value)

    @property
    def n(self) -> int:
        return len(self.rows) - 2

    def state(self, k: int) -> np.ndarray:
        return np.array([self.get(k, c) for c in ("gap", "v", "vl")])

    def set_state(self, k: int, x) -> None:
        for c, v in zip(("gap", "v", "vl"), x, strict=True):
            self.set(k, c, float(v))

    def resimulate(self, start: int) -> None:
        """Recompute the states after step ``start`` from the recorded inputs by the model
        (floats), as a forger keeping the transitions consistent would."""
        T = 1 / self.summary["config"]["policy_frequency"]
        n_sub = self.summary["config"]["simulation_frequency"] // \
            self.summary["config"]["policy_frequency"]
        c = (n_sub - 1) / (2 * n_sub)
        for k in range(start, self.n):
            g, v, vl = self.state(k)
            u, w = self.get(k, "u"), self.get(k, "w")
            self.set_state(k + 1, (g - T * v + T * vl - c * T * T * u + c * T * T * w,
                                   v + T * u, vl + T * w))

    def rederive(self) -> None:
        """Make summary.json and the derived columns agree with the edited states (the
        forger's consistent edit), using the run's own definitions."""
        from scenarios.episode import CSV_COLUMNS  # noqa: F401  (the columns edited)
        from scenarios.library import Scenario
        from scripts.audit import robustness_so_far

        sc = Scenario.from_dict(self.summary["config"])
        states = np.array([self.state(k) for k in range(self.n + 1)])
        u = np.array([self.get(k, "u") for k in range(self.n)])
        w = np.array([self.get(k, "w") for k in range(self.n)])
        rho = robustness_so_far(sc.spec().phi, states, u, w)
        for k in range(self.n):
            self.set(k, "robustness_so_far", float(rho[k]))
        s = self.summary
        s["min_gap"] = float(np.min(states[:, 0]))
        s["robustness"] = float(rho[-1])
        s["collided"] = bool(states[-1, 0] <= 0)
        s["satisfied"] = bool(s["robustness"] >= 0 and not s["collided"])
        s["final_speed"] = float(states[-1, 1])
        s["mean_speed"] = float(np.mean(states[:, 1]))
        s["phi"] = sc.phi_text
        verdicts = [self.rows[k + 1][self.col("verdict")] for k in range(self.n)]
        s["verdicts"] = {v: verdicts.count(v) for v in s["verdicts"]}
        if self.certs is not None:
            s["certified_steps"] = sum(1 for r in self.certs if r["certificate"] is not None)

    def save(self) -> None:
        (self.d / "summary.json").write_text(json.dumps(self.summary, indent=2) + "\n")
        buf = io.StringIO()
        csv.writer(buf).writerows(self.rows)
        (self.d / "trajectory.csv").write_text(buf.getvalue())
        if self.certs is not None:
            (self.d / "certificates.jsonl").write_text(
                "".join(json.dumps(r) + "\n" for r in self.certs))


def _exact(x: float) -> str:
    return str(Fraction(x))


# ============================================================================ tamperings
# Each edits the run consistently; the expected text must appear in a failure.


def t_last_state_into_collision(r: Run):
    r.set(r.n, "gap", -0.5)
    r.rederive()


def t_middle_gap_moved(r: Run):
    r.set(4, "gap", r.get(4, "gap") + 1.0)
    r.rederive()


def t_speed_moved(r: Run):
    r.set(5, "v", r.get(5, "v") - 0.01)
    r.rederive()


def t_lead_speed_moved(r: Run):
    r.set(3, "vl", r.get(3, "vl") + 0.5)
    r.rederive()


def t_state_moved_by_1e_6(r: Run):
    r.set(6, "gap", r.get(6, "gap") + 1e-6)
    r.rederive()


def t_disturbance_outside_w(r: Run):
    r.set(3, "w", -7.0)  # W = [-6, 3]; the states follow the model with it
    r.resimulate(3)
    r.rederive()


def t_disturbance_edited(r: Run):
    r.set(4, "w", r.get(4, "w") + 1.0)  # the lead braked less, the states say otherwise
    r.rederive()


def t_input_and_plan_changed(r: Run):
    u = r.get(3, "u") + 0.5
    r.set(3, "u", u)
    r.certs[3]["u"] = [u]
    r.certs[3]["certificate"]["controls"][0] = [_exact(u)]
    r.rederive()  # the next recorded state contradicts the model


def t_input_off_by_1e_9(r: Run):
    r.set(3, "u", r.get(3, "u") + 1e-9)
    r.certs[3]["u"] = [r.get(3, "u")]


def t_input_outside_u(r: Run):
    u = -7.0
    r.set(2, "u", u)
    r.certs[2]["u"] = [u]
    r.certs[2]["certificate"]["controls"][0] = [_exact(u)]
    r.resimulate(2)
    r.rederive()


def t_robustness_column(r: Run):
    r.set(4, "robustness_so_far", r.get(4, "robustness_so_far") + 1.0)


def t_certified_relabelled_fallback(r: Run):
    r.set(4, "verdict", "fallback")
    r.certs[4]["verdict"] = "fallback"
    r.summary["verdicts"]["dominant"] -= 1
    r.summary["verdicts"]["fallback"] += 1


def t_certified_relabelled_fallback_no_certificate(r: Run):
    t_certified_relabelled_fallback(r)
    r.certs[4]["certificate"] = None
    r.summary["certified_steps"] -= 1


def t_time_column(r: Run):
    r.set(5, "time", r.get(5, "time") + 0.01)


def t_last_step_dropped(r: Run):
    del r.rows[-1]
    for i in range(r.col("u"), len(r.rows[0])):
        r.rows[-1][i] = ""
    r.certs.pop()
    r.summary["steps"] -= 1
    r.summary["verdicts"]["dominant"] -= 1
    r.summary["oracle_calls"] = sum(int(x[r.col("oracle_calls")]) for x in r.rows[1:-1])
    r.rederive()


def t_oracle_calls_column(r: Run):
    r.set(2, "oracle_calls", int(r.get(2, "oracle_calls")) + 5)


def t_latency_column(r: Run):
    r.set(0, "latency_ms", 1e6)


def t_plan_that_does_not_win(r: Run):
    controls = r.certs[5]["certificate"]["controls"]
    for t in range(1, 5):
        controls[t] = ["3"]  # full throttle after the applied input (kept)


def t_window_moved(r: Run):
    r.certs[2]["certificate"]["x_start"][0] += 10.0


def t_record_step_renumbered(r: Run):
    r.certs[3]["k"] = 4


def t_record_dropped(r: Run):
    del r.certs[6]


def t_lookahead_not_the_tail(r: Run):
    r.certs[1]["certificate"]["controls"][-1] = ["3"]


def t_vacuity_claim_flipped(r: Run):
    r.certs[3]["certificate"]["assumption_satisfiable"] = False


def t_assumption_held_flipped(r: Run):
    # the lead's executed acceleration was admitted; the record claims it was not (and the
    # summary agrees, as a careful forger would make it)
    r.certs[3]["assumption_held"] = False
    r.summary["assumption_broken_steps"] = [3]


def t_assumption_held_dropped(r: Run):
    del r.certs[2]["assumption_held"]


def t_summary_assumption_broken(r: Run):
    r.summary["assumption_broken_steps"] = [1]


def t_fallback_assumption_held(r: Run):
    r.certs[0]["assumption_held"] = True


def t_clock_bound_flipped(r: Run):
    r.certs[2]["clock_bound"] = True


def t_summary_certified_false(r: Run):
    r.summary["certified"] = False
    t_plan_that_does_not_win(r)  # and a plan corrupted


def t_summary_controller_idm(r: Run):
    r.summary["controller"] = "idm"
    r.summary["controller_kind"] = "idm"
    r.summary["certified"] = False
    t_plan_that_does_not_win(r)


def t_summary_collided(r: Run):
    r.summary["collided"] = True
    r.summary["satisfied"] = False


def t_summary_min_gap(r: Run):
    r.summary["min_gap"] += 5.0


def t_summary_robustness(r: Run):
    r.summary["robustness"] += 1.0


def t_summary_satisfied(r: Run):
    r.summary["satisfied"] = not r.summary["satisfied"]


def t_summary_verdicts(r: Run):
    r.summary["verdicts"]["dominant"] -= 1
    r.summary["verdicts"]["reactive"] += 1


def t_summary_certified_steps(r: Run):
    r.summary["certified_steps"] += 1


def t_summary_steps(r: Run):
    r.summary["steps"] = 100


def t_summary_phi(r: Run):
    r.summary["phi"] = "gap >= 0"


def t_summary_speeds(r: Run):
    r.summary["mean_speed"] += 1.0


def t_summary_feasible_start(r: Run):
    r.summary["feasible_start"] = False


def t_summary_oracle_calls(r: Run):
    r.summary["oracle_calls"] += 1


def t_summary_reproducible(r: Run):
    r.summary["reproducible"] = False


def t_config_d_safe_weakened(r: Run):
    r.summary["config"]["d_safe"] = 1.0
    r.rederive()  # the robustness and phi follow: only the bundled reference is left


def t_config_w_narrowed(r: Run):
    r.summary["config"]["al_min"] = -3.0  # the hard-braking lead used -6


def t_config_a_min_changed(r: Run):
    r.summary["config"]["a_min"] = -8.0


def t_config_steps(r: Run):
    r.summary["config"]["steps"] = 9


def t_dominant_relabelled_reactive(r: Run):
    r.set(3, "verdict", "reactive")
    r.certs[3]["verdict"] = "reactive"
    r.summary["verdicts"]["dominant"] -= 1
    r.summary["verdicts"]["reactive"] += 1


def t_reactive_relabelled_dominant(r: Run):
    r.set(1, "verdict", "dominant")
    r.certs[1]["verdict"] = "dominant"
    r.summary["verdicts"]["reactive"] -= 1
    r.summary["verdicts"]["dominant"] += 1


def t_fallback_relabelled_dominant(r: Run):
    r.set(0, "verdict", "dominant")
    r.certs[0]["verdict"] = "dominant"
    r.summary["verdicts"] = {"dominant": 1, "reactive": 0, "shifted": 0, "fallback": 1}
    r.summary["feasible_start"] = True


def t_fallback_input_changed(r: Run):
    u = r.get(0, "u") + 1.0
    r.set(0, "u", u)
    r.certs[0]["u"] = [u]
    r.resimulate(0)
    r.rederive()


def t_collision_hidden(r: Run):
    r.set(r.n, "gap", 0.5)
    r.rederive()


def t_strategy_move_changed(r: Run):
    v = r.certs[1]["certificate"]["strategy"]["v"]
    v[0][0] = str(Fraction(v[0][0]) + Fraction(1, 2**20))


def t_strategy_does_not_win(r: Run):
    strat = r.certs[2]["certificate"]["strategy"]
    for t in range(1, len(strat["v"])):
        strat["v"][t] = ["2"]  # the ego's input after the first: full throttle


def t_strategy_depth(r: Run):
    r.certs[1]["certificate"]["depth"] = 1  # an affine chain recorded as a tree's depth


def t_plan_depth(r: Run):
    r.certs[3]["certificate"]["depth"] = 0  # a plan recorded as a strategy's depth


def t_idm_input_outside_u(r: Run):
    r.set(2, "u", 5.0)  # a_max = 3
    r.resimulate(2)
    r.rederive()


def t_idm_relabelled_certified(r: Run):
    r.summary["certified"] = True


def t_idm_state_edited(r: Run):
    r.set(3, "gap", r.get(3, "gap") - 2.0)
    r.rederive()


TAMPERINGS: list[tuple[str, Callable, str]] = [
    ("rhc", t_last_state_into_collision, "contradicts the model"),
    ("rhc", t_middle_gap_moved, "step 3->4: the recorded state contradicts the model: gap"),
    ("rhc", t_speed_moved, "step 4->5: the recorded state contradicts the model: v"),
    ("rhc", t_lead_speed_moved, "step 2->3: the recorded state contradicts the model: vl"),
    ("rhc", t_state_moved_by_1e_6, "step 5->6: the recorded state contradicts the model"),
    ("rhc", t_disturbance_outside_w, "step 3: the recorded disturbance w = -7.0 is outside W"),
    ("rhc", t_disturbance_edited, "step 4->5: the recorded state contradicts the model"),
    ("rhc", t_input_and_plan_changed, "step 3->4: the recorded state contradicts the model"),
    ("rhc", t_input_off_by_1e_9, "step 3 (dominant): the applied input"),
    ("rhc", t_input_outside_u, "step 2: the applied input u = -7.0 is outside U"),
    ("rhc", t_robustness_column, "step 4: robustness_so_far is"),
    ("rhc", t_certified_relabelled_fallback, "step 4 (fallback): the record has a certificate"),
    ("rhc", t_certified_relabelled_fallback_no_certificate,
     "step 4 (fallback): the applied input"),
    ("rhc", t_time_column, "step 5: time"),
    ("rhc", t_last_step_dropped, "trajectory.csv has 7 steps, the config 8"),
    ("rhc", t_oracle_calls_column, "summary.json: oracle_calls"),
    ("rhc", t_latency_column, "summary.json: step_latency_ms"),
    ("rhc", t_plan_that_does_not_win, "step 5 (dominant): synth.exact.certify refutes the plan"),
    ("rhc", t_window_moved, "step 2 (dominant): the window starts at"),
    ("rhc", t_record_step_renumbered, "step 3: the record says 'dominant' at step 4"),
    ("rhc", t_record_dropped, "certificates.jsonl has 7 steps, trajectory.csv 8"),
    ("rhc", t_lookahead_not_the_tail, "step 1 (dominant): the plan's look-ahead"),
    ("rhc", t_vacuity_claim_flipped, "step 3 (dominant): the record says assumption_satisfiable"),
    ("rhc", t_clock_bound_flipped, "summary.json: reproducible"),
    ("rhc", t_assumption_held_flipped,
     "step 3 (dominant): the record says assumption_held False, the executed disturbance"),
    ("reactive", t_assumption_held_dropped, "step 2 (reactive): the record says "
     "assumption_held '(missing)'"),
    ("rhc", t_summary_assumption_broken, "summary.json: assumption_broken_steps"),
    ("fallback", t_fallback_assumption_held, "step 0 (fallback): the record says "
     "assumption_held True"),
    ("rhc", t_summary_certified_false, "summary.json: certified is False"),
    ("rhc", t_summary_controller_idm, "summary.json: controller is 'idm'"),
    ("rhc", t_summary_collided, "summary.json: collided is True"),
    ("rhc", t_summary_min_gap, "summary.json: min_gap"),
    ("rhc", t_summary_robustness, "summary.json: robustness"),
    ("rhc", t_summary_satisfied, "summary.json: satisfied"),
    ("rhc", t_summary_verdicts, "summary.json: verdicts"),
    ("rhc", t_summary_certified_steps, "summary.json: certified_steps"),
    ("rhc", t_summary_steps, "summary.json: steps is 100"),
    ("rhc", t_summary_phi, "summary.json: phi"),
    ("rhc", t_summary_speeds, "summary.json: mean_speed"),
    ("rhc", t_summary_feasible_start, "summary.json: feasible_start"),
    ("rhc", t_summary_oracle_calls, "summary.json: oracle_calls"),
    ("rhc", t_summary_reproducible, "summary.json: reproducible"),
    ("rhc", t_config_w_narrowed, "is outside W = [-3, 3]"),
    ("rhc", t_config_a_min_changed, "the plan has 35 rows, the window 27"),
    ("rhc", t_config_steps, "trajectory.csv has 8 steps, the config 9"),
    ("rhc", t_dominant_relabelled_reactive, "step 3 (reactive): a reactive step's certificate"),
    ("reactive", t_reactive_relabelled_dominant,
     "step 1 (dominant): a reactive step's certificate is an affine strategy"),
    ("fallback", t_fallback_relabelled_dominant,
     "step 0 (dominant): no certificate recorded for a certified verdict"),
    ("fallback", t_fallback_input_changed, "step 0 (fallback): the applied input"),
    ("fallback", t_collision_hidden, "contradicts the model"),
    ("reactive", t_strategy_move_changed, "step 1 (reactive): the applied input"),
    ("reactive", t_strategy_does_not_win, "step 2 (reactive): synth.exact.certify_affine"),
    ("reactive", t_strategy_depth, "step 1 (reactive): the record says depth 1, an affine"),
    ("rhc", t_plan_depth, "step 3 (dominant): the record says depth 0, a plan has none"),
    ("idm", t_idm_input_outside_u, "step 2: the applied input u = 5.0 is outside U"),
    ("idm", t_idm_relabelled_certified, "summary.json: certified is True"),
    ("idm", t_idm_state_edited, "step 2->3: the recorded state contradicts the model"),
]


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("kind", ["rhc", "fallback", "reactive", "idm"])
def test_an_untouched_run_passes(runs, kind, tmp_path, capsys):
    d = _copy(runs[kind], tmp_path)
    report = audit_run(d)
    assert report.ok, report.failures
    assert main(["audit", str(d)]) == 0
    out = capsys.readouterr().out
    assert "PASSED" in out and "transitions x' = A x + B u + C w" in out


def test_every_certified_step_is_reverified(runs):
    assert audit_run(runs["rhc"]).passed["dominant"] == 8
    assert audit_run(runs["reactive"]).passed["reactive"] == 3
    report = audit_run(runs["fallback"])
    assert report.uncertified["fallback"] == 2 and not report.passed  # then the collision


@pytest.mark.parametrize(("kind", "tamper", "expect"), TAMPERINGS,
                         ids=[t[1].__name__[2:] for t in TAMPERINGS])
def test_a_tampered_run_fails_naming_what_is_wrong(runs, tmp_path, kind, tamper, expect):
    d = _copy(runs[kind], tmp_path)
    r = Run(d)
    tamper(r)
    r.save()
    report = audit_run(d)
    assert not report.ok
    assert any(expect in f for f in report.failures), report.failures


def test_the_cli_prints_each_failure_and_exits_1(runs, tmp_path, capsys):
    d = _copy(runs["rhc"], tmp_path)
    r = Run(d)
    t_summary_controller_idm(r)
    r.save()
    assert main(["audit", str(d)]) == 1
    out = capsys.readouterr().out
    assert out.startswith(f"rhsim audit {d}: FAILED")
    assert "FAILED summary.json: controller is 'idm', the recorded run gives 'rhc'" in out
    assert "FAILED step 5 (dominant): synth.exact.certify refutes the plan" in out


def test_the_table_covers_the_issues_33_classes():
    assert len(TAMPERINGS) >= 33


def test_the_model_tolerance_catches_a_micrometre_but_not_the_simulators_rounding(runs):
    # the simulator's float rounding on the recorded run is < 1e-14 of the scale; the
    # tolerance is 1e-9 of it, so an edit of 1e-6 m (table: state_moved_by_1e_6) is caught
    from scenarios.library import Scenario

    r = Run(runs["rhc"])
    sc = Scenario.from_dict(r.summary["config"])
    s = sc.system()
    worst = 0.0
    for k in range(r.n):
        x, xn = r.state(k), r.state(k + 1)
        pred = s.A @ x + s.B[:, 0] * r.get(k, "u") + s.C[:, 0] * r.get(k, "w")
        worst = max(worst, float(np.max(np.abs(xn - pred)) / (1 + np.max(np.abs(xn)))))
    assert worst < 1e-14 < float(TRANSITION_TOL)


def test_a_changed_setting_is_said_plainly_and_fails_with_strict(runs, tmp_path, capsys):
    d = _copy(runs["rhc"], tmp_path)
    r = Run(d)
    r.summary["config"]["eps"] = 0.01  # weaker than the bundled 0.1; nothing else shows it
    r.save()
    report = audit_run(d)
    assert report.ok  # the certificates hold for the recorded settings ...
    assert any(x.startswith("WARNING the guarantee is not the bundled 'follow''s")
               and "eps = 0.01 (bundled 0.1)" in x
               for x in report.differences)  # ... which are said plainly
    assert main(["audit", str(d)]) == 0
    assert "eps = 0.01 (bundled 0.1)" in capsys.readouterr().out
    assert main(["audit", "--strict", str(d)]) == 1
    out = capsys.readouterr().out
    assert "FAILED settings: horizon, eps differ from the bundled 'follow'" in out
    # the spec weakened consistently (phi and robustness re-derived): the same plain words
    d2 = tmp_path / "d2"
    shutil.copytree(runs["rhc"], d2)
    r = Run(d2)
    t_config_d_safe_weakened(r)
    r.save()
    assert main(["audit", "--strict", str(d2)]) == 1
    assert "d_safe = 1.0 (bundled 5.0)" in capsys.readouterr().out
    # the untouched run differs only in run settings (steps, horizon, start), not --strict
    assert main(["audit", "--strict", str(runs["rhc"])]) == 1  # horizon 5 is not 10
    out = capsys.readouterr().out
    assert "horizon = 5 (bundled 10)" in out and "steps = 8 (bundled 100)" in out


def test_the_audit_knows_every_file_a_run_writes():
    from scripts.cli.run import RUN_FILES as WRITTEN

    assert set(WRITTEN) <= set(RUN_FILES)


# ============================================================================ refused input


def _refused(d: Path, capsys, *words: str) -> None:
    assert main(["audit", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def _edit_line(d: Path, name: str, line: int, text: str) -> None:
    lines = (d / name).read_text().splitlines()
    lines[line] = text
    (d / name).write_text("\n".join(lines) + "\n")


MALFORMED = [
    ("certificates removed", lambda d: (d / "certificates.jsonl").unlink(),
     ["certificates.jsonl not found"]),
    ("summary removed", lambda d: (d / "summary.json").unlink(), ["summary.json not found"]),
    ("extra file", lambda d: (d / "notes.txt").write_text("hi"), ["unexpected file(s) notes.txt"]),
    ("extra folder", lambda d: (d / "sub").mkdir(), ["unexpected file(s) sub"]),
    ("line 42", lambda d: _edit_line(d, "certificates.jsonl", 2, "42"),
     ["line 3: expected a JSON object", "got int"]),
    ("line [1,2]", lambda d: _edit_line(d, "certificates.jsonl", 0, "[1,2]"),
     ["line 1: expected a JSON object", "got list"]),
    ("line {}", lambda d: _edit_line(d, "certificates.jsonl", 1, "{}"),
     ["line 2: the record has no"]),
    ("line not JSON", lambda d: _edit_line(d, "certificates.jsonl", 1, '{"k": 1, "verd'),
     ["line 2: not valid JSON"]),
    ("row cut mid-way", lambda d: _edit_line(d, "trajectory.csv", 4, "3,0.6000000000000001,12.4"),
     ["trajectory.csv", "line 5: 3 fields, expected"]),
    ("file cut mid-run", lambda d: (d / "trajectory.csv").write_text(
        "".join((d / "trajectory.csv").read_text().splitlines(True)[:5])),
     ["the last row (the final state) has no input"]),
    ("control 1e999", lambda d: _replace_cell(d, 3, "u", "1e999"),
     ["line 5, u: expected a finite number, got 1e999"]),
    ("control 1e999999999", lambda d: _replace_cell(d, 3, "u", "1e999999999"),
     ["line 5, u: expected a float", "exponent at most 3 digits"]),
    ("state nan", lambda d: _replace_cell(d, 2, "gap", "nan"), ["line 4, gap: expected a float"]),
    ("plan '1e999999999'", lambda d: _plan_entry(d, "1e999999999"),
     ["certificates.jsonl line 3 (step 2) controls: expected an exact rational"]),
    ("plan 5000 digits", lambda d: _plan_entry(d, "1" * 5000), ["expected an exact rational"]),
    ("window 1e999", lambda d: _edit_line(
        d, "certificates.jsonl", 0,
        (d / "certificates.jsonl").read_text().splitlines()[0].replace(
            '"x_start": [', '"x_start": [1e999, ', 1)),
     ["line 1: expected a finite number, got 1e999"]),
    ("NaN in a record", lambda d: _edit_line(
        d, "certificates.jsonl", 0,
        (d / "certificates.jsonl").read_text().splitlines()[0].replace(
            '"x_start": [', '"x_start": [NaN, ', 1)), ["NaN is not a number the run writes"]),
    ("deep nesting", lambda d: _edit_line(d, "certificates.jsonl", 0, "[" * 100000),
     ["certificates.jsonl: line 1"]),
    ("summary not an object", lambda d: (d / "summary.json").write_text("[1, 2]"),
     ["expected a JSON object with a 'config' table"]),
    ("summary binary", lambda d: (d / "summary.json").write_bytes(b"\xff\xfe\x00garbage"),
     ["not UTF-8 text"]),
    ("summary unknown setting", lambda d: _summary(d, lambda s: s["config"].update(speed=3)),
     ["[config]", "unknown setting(s) speed"]),
    ("summary bad setting", lambda d: _summary(d, lambda s: s["config"].update(eps="tiny")),
     ["[config]", "eps"]),
    ("trajectory header", lambda d: _edit_line(d, "trajectory.csv", 0, "a,b,c"),
     ["line 1: expected the header"]),
    ("unknown verdict", lambda d: _replace_cell(d, 1, "verdict", "trust-me"),
     ["unknown verdict 'trust-me'"]),
    ("symlinked summary", lambda d: _symlink(d, "summary.json"), ["not a regular file"]),
    ("summary is a FIFO", lambda d: _fifo(d, "summary.json"), ["not a regular file"]),
]


def _replace_cell(d: Path, k: int, col: str, text: str) -> None:
    rows = list(csv.reader((d / "trajectory.csv").open(newline="")))
    rows[k + 1][rows[0].index(col)] = text
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    (d / "trajectory.csv").write_text(buf.getvalue())


def _plan_entry(d: Path, text: str) -> None:
    lines = (d / "certificates.jsonl").read_text().splitlines()
    rec = json.loads(lines[2])
    rec["certificate"]["controls"][1] = [text]
    lines[2] = json.dumps(rec)
    (d / "certificates.jsonl").write_text("\n".join(lines) + "\n")


def _summary(d: Path, edit) -> None:
    s = json.loads((d / "summary.json").read_text())
    edit(s)
    (d / "summary.json").write_text(json.dumps(s))


def _symlink(d: Path, name: str) -> None:
    (d / name).rename(d.parent / f"real-{name}")
    (d / name).symlink_to(d.parent / f"real-{name}")


def _fifo(d: Path, name: str) -> None:
    (d / name).unlink()
    os.mkfifo(d / name)


@pytest.mark.parametrize(("edit", "words"), [m[1:] for m in MALFORMED],
                         ids=[m[0] for m in MALFORMED])
def test_malformed_input_is_refused_with_exit_2_and_one_line(runs, tmp_path, capsys, edit,
                                                             words):
    d = _copy(runs["rhc"], tmp_path)
    edit(d)
    done = threading.Event()
    result = {}

    def audit():
        try:
            result["rc"] = main(["audit", str(d)])
        finally:
            done.set()

    # the audit must not hang (a FIFO, a huge exponent): run it in a thread with a deadline
    t = threading.Thread(target=audit, daemon=True)
    t.start()
    assert done.wait(60), "rhsim audit hangs"
    assert result["rc"] == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_unreadable_run_dirs_exit_2(tmp_path, capsys):
    _refused(tmp_path / "nope", capsys, "is not a directory")
    (tmp_path / "empty").mkdir()
    _refused(tmp_path / "empty", capsys, "summary.json not found")


# ============================================================================ runs


def test_hard_brake_to_a_stop_has_no_vacuous_certificate():
    # The issue's run: a lead braking to a stop (seed 3); every window from step 49 on used to
    # be vacuous (the inferred past made the assumption false). Now each certified step's
    # assumption is shown satisfiable.
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    sc = get_scenario("follow").with_settings({"steps": "60", "horizon": "5", "budget": "10"})
    res = run_episode(sc, 3, adversary="hard-brake")
    assert res.states[-1, 2] < 1e-9  # the lead has stopped
    certs = [r.certificate for r in res.records]
    assert all(c is not None for c in certs), [r.tiers for r in res.records if not r.certificate]
    assert all(c.assumption_satisfiable for c in certs)
    assert res.summary()["reproducible"]


def test_a_binding_wall_clock_guard_is_reported_as_not_reproducible(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "follow", "--steps", "3", "--horizon", "5", "--set", "budget=0.0001",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reproducible"] is False
    assert "wall-clock guard" in summary["reproducibility"]
    assert "WARNING" in capsys.readouterr().out
    assert audit_run(out).ok  # the clock_bound records and the summary agree


# ============================================================================ properties


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.text(max_size=60),
                 st.from_regex(r"[+-]?[0-9]{1,5}\.?[0-9]{0,5}e[+-]?[0-9]{1,12}", fullmatch=True)))
def test_a_number_is_a_bounded_finite_float_or_refused(text):
    try:
        v = parse_float(text, "cell")
    except ProblemError:
        return
    assert np.isfinite(v) and v == float(text) and len(text.strip()) <= 40


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_every_float_the_run_writes_reads_back_exactly(x):
    assert parse_float(repr(x), "cell") == x
    assert parse_rational(str(Fraction(x)), "plan") == Fraction(x)


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.text(max_size=40), st.integers(), st.floats(), st.none(), st.lists(
    st.integers(), max_size=2), st.from_regex(r"-?\d{1,3}[eE/]\d{1,12}", fullmatch=True)))
def test_a_rational_is_a_over_b_or_refused(value):
    try:
        f = parse_rational(value, "plan")
    except ProblemError:
        return
    assert isinstance(value, str) and f == Fraction(value)


@pytest.fixture(scope="module")
def recorded(runs):
    from scenarios.library import Scenario

    summary = json.loads((runs["rhc"] / "summary.json").read_text())
    return Scenario.from_dict(summary["config"]), _read_trajectory(
        runs["rhc"] / "trajectory.csv"), summary


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(k=st.integers(1, 8), i=st.integers(0, 2), rel=st.floats(1e-8, 1.0),
       sign=st.sampled_from([-1, 1]))
def test_any_recorded_state_moved_beyond_the_tolerance_contradicts_the_model(recorded, k, i,
                                                                             rel, sign):
    import dataclasses

    sc, traj, summary = recorded
    states = traj.states.copy()
    states[k, i] += sign * rel * (1 + np.max(np.abs(states[k])))
    report = AuditReport()
    _transitions(report, sc, dataclasses.replace(traj, states=states), summary)
    assert any(f"{k - 1}->{k}: the recorded state contradicts the model" in f
               for f in report.failures), report.failures
    untouched = AuditReport()
    _transitions(untouched, sc, traj, summary)
    assert untouched.ok


def test_the_cut_in_step_is_checked_against_the_seeds_lane_change():
    """``_cut_in_range`` reads the seed's world (it called the settings object before):
    a recorded cut-in after the drawn lane-change start passes, one before it does not."""
    import math

    from scenarios.library import get_scenario
    from scripts.audit import _cut_in_range

    sc = get_scenario("cut-in")
    start = sc.world_config(0).cut_in.time
    first = math.ceil(start * sc.policy_frequency - 1e-9)
    assert _cut_in_range(sc, {"cut_in_step": first + 1, "seed": 0})
    assert not _cut_in_range(sc, {"cut_in_step": first, "seed": 0})
    assert not _cut_in_range(get_scenario("follow"), {"cut_in_step": first + 1, "seed": 0})
