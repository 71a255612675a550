"""Re-check a recorded run from its files alone (``rhsim audit RUN_DIR``, :mod:`scripts.cli.audit`).

The audit trusts nothing the run concluded: not ``summary.json``'s outcome, not its
``"certified"`` or ``"controller"`` fields, not a verdict column. It rebuilds the scenario
from ``summary.json``'s ``config`` (:meth:`scenarios.library.Scenario.from_dict`: its model,
its sets and its spec), reads the executed states, inputs and disturbances from
``trajectory.csv`` and each step's window and plan from ``certificates.jsonl``, and checks
(docs/design.md, section "What the audit checks"):

1. **The files.** The run directory holds ``summary.json``, ``trajectory.csv`` and, when the
   verdict column is the receding-horizon controller's, ``certificates.jsonl``; besides them
   only the pictures ``rhsim run`` writes (:data:`OPTIONAL_FILES`). A missing or extra file,
   a non-regular file (a FIFO, a symlink), a file over :data:`MAX_FILE_BYTES`, a line that is
   not what the writer writes (``42``, ``[1,2]``, a row cut mid-way), a number that is not a
   finite float of at most :data:`MAX_NUMBER_CHARS` characters (``1e999``), or a rational
   that is not ``a/b`` with at most :data:`MAX_DIGITS` digits (``"1e999999999"``) is refused
   before any arithmetic: :class:`synth.errors.ProblemError`, naming the file and line (exit
   status 2 from the CLI).
2. **Every transition against the model.** For each recorded step ``k``, in exact rationals
   from the floats' binary values, ``|x_{k+1} - (A x_k + B u_k + C w_k + c)|_inf <=
   TRANSITION_TOL (1 + |x_{k+1}|_inf)`` (:data:`TRANSITION_TOL` = 1e-9; highway-env's Euler
   substeps are the linear model exactly and its float simulation differs by at most 2e-15
   of that scale on the bundled scenarios, the model plant by 0). Each ``w_k`` is in W and
   each ``u_k`` in U (exactly), the spec's assumption holds on the recorded trace, the time
   column is ``k T``. Two steps may leave the model, as the world does: the last step of a
   run that collided in highway-env (crash dynamics), when the model's own substeps reach
   ``gap <= 0`` in it; and in a cut-in run, the step into ``cut_in_step`` (the lead changes),
   after which the gap row is held to :data:`CUT_IN_GAP_TOL` (the cut-in car's residual
   heading), the speed rows to the model tolerance.
3. **The certificates** (receding-horizon runs): one record per step, with the step's index,
   verdict and applied input. A certified step (dominant, reactive, shifted) must have a
   certificate whose window is the run's (its start is the recorded state ``hp`` steps back,
   its past inputs the executed ones, its past disturbances reproduce the recorded states)
   and whose plan's first input is exactly the applied float, and the proof must hold:
   :func:`synth.exact.certify` (exact Z3 checks sharing no encoding with the search)
   accepts the plan on the window rebuilt by :func:`mpc.loop.window_problem`, and shows the
   window's assumption can hold (not vacuous); a reactive step's affine strategy is
   re-checked by :func:`synth.exact.certify_affine` after checking that its move, given the
   recorded past disturbances, is the applied input; a tree of affine nodes (``{"tree":
   ...}``) path by path by :func:`synth.exact.verify_affine_tree` (each path's affine nodes
   against the disturbances of its cells, the cells covering each step's set), its
   ``depth`` re-derived. Every certificate's ``depth`` must be the strategy's (0 for an
   affine strategy, ``null`` for a plan). The window's assumption must admit a
   disturbance ball of radius ``ASSUME_WIDTH`` (:func:`synth.admitted.admits_ball`), and the
   record's ``assumption_held`` must be the exact answer for the executed disturbance
   (:func:`synth.admitted.admits_prefix`); the steps it is false for, and recorded states
   that break the assumption, are stated (``NOT COVERED``), not failed: the environment left
   the contract, the run did not lie. A fallback step has no certificate and
   its input must be exactly ``Spec.safe_action`` at the recorded state (so relabelling a
   certified step as fallback, or the reverse, fails).
4. **The outcome, re-derived.** From the recorded states and inputs: the collision, the
   minimum gap, the robustness of ``phi`` per step (the ``robustness_so_far`` column) and
   overall, ``satisfied``, the verdict counts, the certified steps (and those whose
   assumption the executed disturbance broke), the oracle calls, the
   latencies, the speeds, the feasible start, the reproducibility, the controller kind (the
   verdict column and ``certificates.jsonl`` decide it: ``"certified": false`` or
   ``"controller": "idm"`` on a receding-horizon run is a disagreement), ``phi`` and the
   steps; each must equal ``summary.json``'s field (floats exactly: the run writes
   ``repr``).
5. **The settings.** When ``config.name`` is a bundled scenario, every setting that differs
   from the bundled one is said plainly (:attr:`AuditReport.differences`); those that change
   what is guaranteed (:data:`GUARANTEE_KEYS`: the spec, eps, the sets, the horizon, the
   model's rates and plant) are failures with ``strict``.

It prints what it checked and exits 0 when every check holds (PASSED), 1 when one fails
(FAILED, each failure named), 2 when the input is refused (unreadable, missing or extra
files).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import stat
from collections import Counter
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from mpc.config import ADMIT_TOL, ASSUME_WIDTH
from mpc.loop import CERTIFIED, VERDICTS, window_problem
from synth.errors import ProblemError, ProblemTypeError, SolverTimeout
from synth.exact import certify, exact_value
from synth.systems import make_set

#: Relative tolerance of a recorded transition against the exact model (module docstring).
TRANSITION_TOL = Fraction(1, 10**9)
#: [m] After a cut-in car became the lead, the gap row's tolerance per step: its heading
#: still settles, so its x-velocity differs from its speed (at most 0.03 m per step measured
#: on the bundled cut-in, seeds 0 and 3).
CUT_IN_GAP_TOL = Fraction(1, 10)
#: The largest run file read [bytes].
MAX_FILE_BYTES = 256 * 2**20
#: The longest float literal accepted (``repr`` of a float has at most 24 characters).
MAX_NUMBER_CHARS = 40
#: The most digits of a numerator or denominator of an exact rational (a float's binary value
#: needs at most 1074 + 309).
MAX_DIGITS = 1500
#: The files a run directory may hold besides the audited ones.
OPTIONAL_FILES = ("trajectory.png", "episode.gif", "episode.mp4")
RUN_FILES = ("summary.json", "trajectory.csv", "certificates.jsonl", *OPTIONAL_FILES)
#: The settings that change what a certificate guarantees.
GUARANTEE_KEYS = ("policy_frequency", "simulation_frequency", "a_min", "a_max", "plant",
                  "d_safe", "d_max", "v_max", "assume_margin", "v_cap", "terminal_margin",
                  "guarantee", "assume", "horizon", "eps", "al_min", "al_max", "vl_min",
                  "vl_max")
IDM_VERDICT, USER_VERDICT = "idm", "user"

_FLOAT = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d{1,3})?")
_RATIONAL = re.compile(rf"-?\d{{1,{MAX_DIGITS}}}(?:/\d{{1,{MAX_DIGITS}}})?")


@dataclass
class AuditReport:
    """What the audit found: per-verdict counts of re-verified and failed certified steps, the
    uncertified steps, every failure (one line each), what was checked, and the settings that
    differ from the bundled scenario of the same name."""

    passed: Counter = field(default_factory=Counter)
    failed: Counter = field(default_factory=Counter)
    uncertified: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)
    differences: list[str] = field(default_factory=list)
    coverage: list[str] = field(default_factory=list)  # what the certificates do not cover

    @property
    def ok(self) -> bool:
        return not self.failures

    def fail(self, what: str, verdict: str | None = None) -> None:
        self.failures.append(what)
        if verdict is not None:
            self.failed[verdict] += 1

    def lines(self) -> list[str]:
        out = [f"  checked: {c}" for c in self.checked]
        for v in sorted(set(self.passed) | set(self.failed)):
            out.append(f"  {v}: {self.passed[v]} re-verified, {self.failed[v]} failed")
        for v, n in sorted(self.uncertified.items()):
            out.append(f"  {v}: {n} uncertified (its input checked, no proof to re-check)")
        out += [f"  settings: {d}" for d in self.differences]
        out += [f"  NOT COVERED {c}" for c in self.coverage]
        out += [f"  FAILED {f}" for f in self.failures[:20]]
        if len(self.failures) > 20:
            out.append(f"  ... and {len(self.failures) - 20} more failures")
        return out


# ============================================================================ reading


def _refuse(msg: str, src: Path | str, key: str | None = None) -> ProblemError:
    return ProblemError(msg, str(src), key=key)


def _read_text(path: Path) -> str:
    """A run file's text: a regular file (not a symlink, FIFO or folder), at most
    :data:`MAX_FILE_BYTES`, UTF-8."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise _refuse("not found", path) from None
    if not stat.S_ISREG(st.st_mode):
        raise _refuse("not a regular file (a symlink, FIFO or folder is refused)", path)
    if st.st_size > MAX_FILE_BYTES:
        raise _refuse(f"{st.st_size} bytes, more than a run file may have "
                      f"({MAX_FILE_BYTES})", path)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(MAX_FILE_BYTES + 1)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _refuse(f"not UTF-8 text ({exc.reason} at byte {exc.start})", path) from None


def parse_float(text: str, where: str, *, allow_inf: bool = False) -> float:
    """A float literal of at most :data:`MAX_NUMBER_CHARS` characters with an exponent of at
    most 3 digits, finite unless ``allow_inf`` (then also ``inf``): else ProblemError naming
    ``where``. Never evaluates anything longer (no ``1e999999999``)."""
    if not isinstance(text, str):
        raise ProblemTypeError(f"{where}: expected a number, got {type(text).__name__}")
    t = text.strip()
    if allow_inf and t in ("inf", "Infinity"):
        return math.inf
    if len(t) > MAX_NUMBER_CHARS or not _FLOAT.fullmatch(t):
        raise ProblemError(f"{where}: expected a float (at most {MAX_NUMBER_CHARS} characters, "
                           f"exponent at most 3 digits), got {_short(t)}")
    v = float(t)
    if not math.isfinite(v):
        raise ProblemError(f"{where}: expected a finite number, got {_short(t)}")
    return v


def parse_rational(text, where: str) -> Fraction:
    """An exact rational as ``certificates.jsonl`` writes it (``str(Fraction)``: ``"a"`` or
    ``"a/b"``, at most :data:`MAX_DIGITS` digits each): else ProblemError naming ``where``."""
    if not isinstance(text, str) or not _RATIONAL.fullmatch(text):
        raise ProblemError(f"{where}: expected an exact rational 'a/b' (at most {MAX_DIGITS} "
                           f"digits each), got {_short(repr(text))}")
    num, _, den = text.partition("/")
    if den and int(den) == 0:
        raise ProblemError(f"{where}: zero denominator in {_short(text)}")
    return Fraction(int(num), int(den) if den else 1)


def _short(t: str) -> str:
    return t if len(t) <= 40 else t[:37] + "..."


def _json(text: str, where: str, *, allow_inf: bool = False):
    """JSON with every number bounded before it is converted (module docstring)."""
    def num(s):
        return parse_float(s, where)

    def integer(s):
        if len(s) > 20:
            raise ProblemError(f"{where}: integer of {len(s)} digits")
        return int(s)

    def const(s):
        if allow_inf and s in ("Infinity", "-Infinity"):
            return math.inf if s[0] == "I" else -math.inf
        raise ProblemError(f"{where}: {s} is not a number the run writes")

    try:
        return json.loads(text, parse_float=num, parse_int=integer, parse_constant=const)
    except json.JSONDecodeError as exc:
        raise ProblemError(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno} column "
                           f"{exc.colno})") from None
    except RecursionError:
        raise ProblemError(f"{where}: JSON nested too deeply") from None


@dataclass
class _Trajectory:
    """``trajectory.csv`` parsed: N steps, N + 1 states."""

    states: np.ndarray  # (N+1, 3)
    times: list[float]  # (N+1,)
    u: np.ndarray  # (N,)
    w: np.ndarray  # (N,)
    verdicts: list[str]
    latency: list[float] | None
    calls: list[int]
    rho: list[float]

    @property
    def n(self) -> int:
        return len(self.u)


def _read_trajectory(path: Path) -> _Trajectory:
    from scenarios.episode import CSV_COLUMNS

    text = _read_text(path)
    rows = list(csv.reader(io.StringIO(text, newline=""), strict=True)) if text else []
    if not rows or tuple(rows[0]) != tuple(CSV_COLUMNS):
        raise _refuse(f"line 1: expected the header {','.join(CSV_COLUMNS)}", path)
    cols = {c: i for i, c in enumerate(CSV_COLUMNS)}
    body = rows[1:]
    if not body:
        raise _refuse("no rows (expected one per step and the final state)", path)
    states, times, u, w, verdicts, latency, calls, rho = [], [], [], [], [], [], [], []
    for i, row in enumerate(body):
        line = i + 2
        if len(row) != len(CSV_COLUMNS):
            raise _refuse(f"line {line}: {len(row)} fields, expected {len(CSV_COLUMNS)} (a row "
                          "cut mid-way?)", path)
        where = f"{path}: line {line}"
        if row[cols["k"]] != str(i):
            raise _refuse(f"line {line}: k is {_short(row[cols['k']])!r}, expected {i}", path)
        last = i == len(body) - 1
        times.append(parse_float(row[cols["time"]], f"{where}, time"))
        states.append([parse_float(row[cols[c]], f"{where}, {c}") for c in ("gap", "v", "vl")])
        rest = [row[cols[c]] for c in CSV_COLUMNS[cols["u"]:]]
        if last:
            if any(rest):
                raise _refuse(f"line {line}: the last row (the final state) has no input, "
                              "verdict or timing; the file ends mid-run?", path)
            break
        u.append(parse_float(row[cols["u"]], f"{where}, u"))
        w.append(parse_float(row[cols["w"]], f"{where}, w"))
        verdicts.append(row[cols["verdict"]])
        if "latency_ms" in cols:
            latency.append(parse_float(row[cols["latency_ms"]], f"{where}, latency_ms"))
        c = row[cols["oracle_calls"]]
        if not re.fullmatch(r"\d{1,12}", c):
            raise _refuse(f"line {line}: oracle_calls {_short(c)!r} is not a count", path)
        calls.append(int(c))
        rho.append(parse_float(row[cols["robustness_so_far"]], f"{where}, robustness_so_far",
                               allow_inf=True))
    return _Trajectory(np.array(states, float), times, np.array(u, float), np.array(w, float),
                       verdicts, latency if "latency_ms" in cols else None, calls, rho)


def _read_certificates(path: Path) -> list[dict]:
    text = _read_text(path)
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    out = []
    for i, line in enumerate(lines):
        rec = _json(line, f"{path}: line {i + 1}")
        if not isinstance(rec, dict):
            raise _refuse(f"line {i + 1}: expected a JSON object (one step's record), got "
                          f"{type(rec).__name__}", path)
        missing = sorted({"k", "verdict", "u", "certificate"} - set(rec))
        if missing:
            raise _refuse(f"line {i + 1}: the record has no {', '.join(missing)}", path)
        out.append(rec)
    return out


def _scenario(config: dict, src: Path):
    from scenarios.library import Scenario

    try:
        return Scenario.from_dict(config)
    except ProblemError as exc:
        raise ProblemError(str(exc), str(src), key="config") from None


# ============================================================================ the audit


def audit_run(run_dir: str | Path, *, strict: bool = False) -> AuditReport:
    """Audit the run in ``run_dir`` (module docstring). Raises ProblemError when the input
    is refused (missing, extra or malformed files); ``strict`` also fails settings that
    differ from the bundled scenario's in what is guaranteed (:data:`GUARANTEE_KEYS`)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ProblemError(f"{run_dir} is not a directory (expected a run directory written by "
                           "`rhsim run`)")
    names = sorted(os.listdir(run_dir))
    extra = [n for n in names if n not in RUN_FILES]
    if extra:
        raise _refuse(f"unexpected file(s) {', '.join(extra)}: a run directory holds only "
                      f"{', '.join(RUN_FILES)}", run_dir)
    for n in ("summary.json", "trajectory.csv"):
        if n not in names:
            raise _refuse(f"{n} not found: a run directory written by `rhsim run` has "
                          "summary.json and trajectory.csv (and certificates.jsonl for the "
                          "rhc controller)", run_dir)
    summary_path = run_dir / "summary.json"
    summary = _json(_read_text(summary_path), str(summary_path), allow_inf=True)
    if not isinstance(summary, dict) or not isinstance(summary.get("config"), dict):
        raise _refuse("expected a JSON object with a 'config' table", summary_path)
    if summary.get("kind") == "lane-change":  # its own model and files (scripts.audit_lateral)
        from scripts.audit_lateral import audit_lane_change
        return audit_lane_change(run_dir, summary, AuditReport(), _proof, parse_rational,
                                 (_check_tree, _tree_of),
                                 (_inferred, _covered, say_broken, assumption_on_trace))
    traj = _read_trajectory(run_dir / "trajectory.csv")
    kind = _controller_kind(traj.verdicts, run_dir / "trajectory.csv")
    cert_path = run_dir / "certificates.jsonl"
    certs = None
    if kind == "rhc":
        if "certificates.jsonl" not in names:
            raise _refuse("certificates.jsonl not found, but trajectory.csv's verdicts are the "
                          "rhc controller's (dominant/reactive/shifted/fallback): its "
                          "certificates are what the audit re-checks", run_dir)
        certs = _read_certificates(cert_path)
    elif "certificates.jsonl" in names:
        raise _refuse(f"certificates.jsonl present, but trajectory.csv's verdicts are "
                      f"{kind!r}'s, which certify nothing", run_dir)
    sc = _scenario(summary["config"], summary_path)

    report = AuditReport()
    _settings(report, sc, strict)
    _transitions(report, sc, traj, summary)
    if certs is not None:
        _certificates(report, sc, traj, certs)
    else:
        report.uncertified[kind] += traj.n
    _outcome(report, sc, traj, summary, kind, certs)
    return report


def _controller_kind(verdicts: list[str], src: Path) -> str:
    """Which controller wrote the verdict column: ``rhc`` (its verdicts), ``idm`` or ``user``."""
    kinds = {"rhc" if v in VERDICTS else v if v in (IDM_VERDICT, USER_VERDICT) else None
             for v in verdicts}
    if None in kinds:
        bad = next(v for v in verdicts if v not in VERDICTS and v not in (IDM_VERDICT,
                                                                         USER_VERDICT))
        raise _refuse(f"unknown verdict {_short(bad)!r}; known: "
                      f"{', '.join((*VERDICTS, IDM_VERDICT, USER_VERDICT))}", src)
    if len(kinds) > 1:
        raise _refuse(f"the verdict column mixes controllers ({', '.join(sorted(kinds))})", src)
    return kinds.pop() if kinds else "rhc"


def _settings(report: AuditReport, sc, strict: bool) -> None:
    """Say which settings differ from the bundled scenario of the same name (module
    docstring, 5)."""
    from scenarios.library import BUNDLED, get_scenario

    if sc.name not in BUNDLED:
        report.differences.append(f"scenario {sc.name!r} is not bundled: its recorded settings "
                                  "are audited as they are, against no reference")
        return
    ref = get_scenario(sc.name).to_dict()
    mine = sc.to_dict()
    diff = [k for k in ref if mine[k] != ref[k]]
    weak = [k for k in diff if k in GUARANTEE_KEYS]
    if weak:
        report.differences.append(
            f"WARNING the guarantee is not the bundled {sc.name!r}'s: "
            + ", ".join(f"{k} = {mine[k]!r} (bundled {ref[k]!r})" for k in weak)
            + "; the certificates are checked for the recorded settings")
        if strict:
            report.fail(f"settings: {', '.join(weak)} differ from the bundled {sc.name!r} "
                        "(--strict)")
    other = [k for k in diff if k not in GUARANTEE_KEYS]
    if other:
        report.differences.append(
            f"run settings differ from the bundled {sc.name!r}: "
            + ", ".join(f"{k} = {mine[k]!r} (bundled {ref[k]!r})" for k in other))
    if not diff:
        report.differences.append(f"the bundled {sc.name!r}'s, unchanged")


# ------------------------------------------------------------------- transitions


def _transitions(report: AuditReport, sc, traj: _Trajectory, summary: dict) -> None:
    """Every recorded step against the exact model, W, U and the assumption (module
    docstring, 2)."""
    system, spec = sc.system(), sc.spec()
    A, B, C, c = (np.array(m, dtype=object) for m in
                  (system.A_exact, system.B_exact, system.C_exact, system.c_exact))
    U = make_set(spec.bounds[system.inputs[0]])
    W = make_set(spec.bounds[system.disturbances[0]])
    n, T = traj.n, sc.period
    times = np.arange(n + 1) * T
    for k in range(n + 1):
        if traj.times[k] != float(times[k]):
            report.fail(f"trajectory.csv step {k}: time {traj.times[k]!r}, expected k T = "
                        f"{float(times[k])!r}")
            break
    cut = summary.get("cut_in_step")
    cut_ok = _cut_in_range(sc, summary)
    collided = bool(traj.n and traj.states[-1, 0] <= 0) or summary.get("collided") is True
    off = []
    for k in range(n):
        u, w = float(traj.u[k]), float(traj.w[k])
        if not U.contains(exact_value(u)):
            report.fail(f"step {k}: the applied input u = {u!r} is outside U = {U}")
        if not W.contains(exact_value(w)):
            report.fail(f"step {k}: the recorded disturbance w = {w!r} is outside W = {W}")
        x = [exact_value(v) for v in traj.states[k]]
        xn = [exact_value(v) for v in traj.states[k + 1]]
        pred = A.dot(x) + B.dot([exact_value(u)]) + C.dot([exact_value(w)]) + c
        err = [abs(a - b) for a, b in zip(xn, pred, strict=True)]
        scale = 1 + max(abs(v) for v in xn)
        tol = TRANSITION_TOL * scale
        if max(err) <= tol:
            continue
        if k == n - 1 and collided and sc.plant == "highway" and _crashes(sc, x, u, w):
            off.append(f"{k}->{k + 1} (the collision)")
            continue
        if cut_ok and isinstance(cut, int) and k + 1 >= cut:
            if k + 1 == cut and err[1] <= tol:
                off.append(f"{k}->{k + 1} (the cut-in car becomes the lead)")
                continue
            if k + 1 > cut and err[0] <= CUT_IN_GAP_TOL and max(err[1:]) <= tol:
                off.append(f"{k}->{k + 1} (the cut-in car settles, gap off by "
                           f"{float(err[0]):.1e} m)")
                continue
        worst = max(range(len(err)), key=lambda i: err[i])
        report.fail(f"step {k}->{k + 1}: the recorded state contradicts the model: "
                    f"{system.states[worst]} = {float(xn[worst])!r}, the model gives "
                    f"{float(pred[worst])!r} from the recorded x_{k}, u_{k}, w_{k} (off by "
                    f"{float(err[worst]):.3g}, tolerance {float(tol):.3g})")
    checked = f"{n} transitions x' = A x + B u + C w against the exact model (tolerance " \
              f"{float(TRANSITION_TOL):g} (1 + |x'|)), u in U = {U}, w in W = {W}"
    if off:
        checked += f"; outside the model, as the world is: {', '.join(off[:4])}" + \
            (f" and {len(off) - 4} more" if len(off) > 4 else "")
    report.checked.append(checked)
    _assumption(report, spec, traj)


def _cut_in_range(sc, summary: dict) -> bool:
    """Whether the recorded ``cut_in_step`` can be the cut-in: the scenario has a cut-in
    (highway) and the step comes after the lane change the seed draws."""
    cut = summary.get("cut_in_step")
    if cut is None:
        return False
    seed = summary.get("seed")
    if sc.cut_in_time < 0 or not isinstance(seed, int) or isinstance(cut, bool) or \
            not isinstance(cut, int):
        return False
    start = sc.world_config(seed).cut_in.time  # the lane change starts at the first k T >= start
    return cut > math.ceil(start * sc.policy_frequency - 1e-9)


def _crashes(sc, x, u, w) -> bool:
    """Whether the model's own Euler substeps (highway-env's) reach ``gap <= 0`` in the step
    from ``x`` under ``u, w``: a collision the crash dynamics then took over from."""
    N = sc.simulation_frequency // sc.policy_frequency
    dt = Fraction(1, sc.simulation_frequency)
    g, v, vl = x
    u, w = exact_value(u), exact_value(w)
    for _ in range(N):
        g += dt * (vl - v)
        v, vl = v + dt * u, vl + dt * w
        if g <= 0:
            return True
    return False


def _assumption(report: AuditReport, spec, traj: _Trajectory) -> None:
    """The spec's assumption (what every certificate assumed of the environment) on the
    recorded trace, at every state its reads fit in. An environment that breaks it is not a
    fault of the run: it is said (``NOT COVERED``), and the certified steps it concerns must
    say so in their records (``assumption_held``, checked by :func:`_certificates`)."""
    from scenarios.episode import robustness_per_step

    if spec.assume is None or traj.n == 0:
        return
    rho = robustness_per_step(spec.assume, traj.states, traj.u, traj.w)
    assumption_on_trace(report, spec.assume, rho, traj.states)


def assumption_on_trace(report: AuditReport, assume, rho, states) -> None:
    """Say (``NOT COVERED``) or check that the assumption ``assume`` holds on a recorded trace
    whose per-state robustness is ``rho`` (:func:`_assumption`; also
    :mod:`scripts.audit_lateral`'s)."""
    scale = 1 + float(np.max(np.abs(states)))
    bad = [t for t, r in enumerate(rho) if not r >= -float(TRANSITION_TOL) * scale]
    if bad:
        report.coverage.append(
            f"the recorded trace breaks the assumption {assume} at {len(bad)} state(s) "
            f"from step {bad[0]} (robustness {rho[bad[0]]:.6g}): the environment left what "
            "the certificates assume")
    else:
        report.checked.append(f"the assumption {assume} holds on the recorded trace "
                              f"({len(rho)} states)")


# ------------------------------------------------------------------- certificates


def _certificates(report: AuditReport, sc, traj: _Trajectory, certs: list[dict]) -> None:
    """Each step's record against the trajectory, each certified step's proof, each
    fallback's safe action (module docstring, 3)."""
    from mpc.plans import Plans

    spec, system = sc.spec(), sc.system()
    H, M = sc.horizon, spec.lookahead(system)
    plans = Plans(system, spec)
    if len(certs) != traj.n:
        report.fail(f"certificates.jsonl has {len(certs)} steps, trajectory.csv {traj.n}",
                    "run")
    tail = [tuple(exact_value(v) for v in spec.tail)] * M if M else []
    seen = _inferred(system, spec, traj.states, traj.u)
    broken = []
    for k, (rec, verdict) in enumerate(zip(certs, traj.verdicts, strict=False)):
        u = float(traj.u[k])
        if rec.get("k") != k or rec.get("verdict") != verdict:
            report.fail(f"step {k}: the record says {_short(repr(rec.get('verdict')))} at step "
                        f"{_short(repr(rec.get('k')))}, trajectory.csv {verdict!r} at {k}",
                        verdict)
            continue
        if rec.get("u") != [u]:
            report.fail(f"step {k}: the applied input u = {u!r} (trajectory.csv) is not the "
                        f"record's {_short(repr(rec.get('u')))} (certificates.jsonl)", verdict)
            continue
        if not isinstance(rec.get("clock_bound", False), bool):
            report.fail(f"step {k}: clock_bound must be true or false", verdict)
            continue
        cert = rec["certificate"]
        if verdict not in CERTIFIED:  # fallback: no proof, the safe action exactly
            safe = float(plans.safe_action(traj.states[k])[0])
            if cert is not None:
                report.fail(f"step {k} (fallback): the record has a certificate, a fallback "
                            "step has none (relabelled?)", verdict)
            elif u != safe:
                report.fail(f"step {k} (fallback): the applied input {u!r} is not the safe "
                            f"action {safe!r} at the recorded state", verdict)
            elif rec.get("assumption_held") is not None:
                report.fail(f"step {k} (fallback): the record says assumption_held "
                            f"{_short(repr(rec.get('assumption_held')))}, but an uncertified "
                            "step assumed nothing", verdict)
            else:
                report.uncertified[verdict] += 1
            continue
        why = _check_step(k, verdict, cert, u, traj.states, traj.u, system, spec, H, sc, tail)
        if why is None:
            why, held = _covered(k, rec, cert, system, spec, H, sc, seen)
            broken += [k] if held is False else []
        if why is None:
            report.passed[verdict] += 1
        else:
            report.fail(f"step {k} ({verdict}): {why}", verdict)
    say_broken(report, broken)


def say_broken(report: AuditReport, broken: list[int]) -> None:
    """What the certified steps whose executed disturbance broke their assumption (``broken``)
    do not cover (``NOT COVERED``), and what :func:`_covered` checked (also
    :mod:`scripts.audit_lateral`'s)."""
    if broken:
        report.coverage.append(
            f"the executed disturbance broke the assumption of certified step(s) "
            f"{_steps_text(broken)} (the records say assumption_held false): their "
            "certificates do not cover what happened")
    report.checked.append(
        f"each certified window's assumption admits a disturbance ball of radius "
        f"{ASSUME_WIDTH:g} (not nearly vacuous), and each record's assumption_held is the "
        "exact answer for the executed disturbance")


def _steps_text(ks: list[int]) -> str:
    shown = ", ".join(str(k) for k in ks[:10])
    return shown + (f" and {len(ks) - 10} more" if len(ks) > 10 else "")


def _inferred(system, spec, states, us) -> list[tuple[np.ndarray, bool]]:
    """The disturbance the loop's estimator read from each recorded step and whether it cut
    the history there (:class:`mpc.estimator.Estimator` replayed on the recorded floats
    ``states`` and inputs ``us``, one row or scalar per step: the same computation, so the
    same numbers). Also :mod:`scripts.audit_lateral`'s."""
    from mpc.estimator import Estimator

    est = Estimator(system, spec.bounds)
    est.reset(states[0])
    return [est.observe(np.atleast_1d(us[k]), states[k + 1]) for k in range(len(us))]


def _covered(k, rec, cert, system, spec, H, sc, seen) -> tuple[str | None, bool | None]:
    """A certified step whose proof holds: its window's assumption admits a ball of radius
    ``ASSUME_WIDTH`` (:func:`synth.admitted.admits_ball`, exactly), and the record's
    ``assumption_held`` is whether the executed disturbance (as the estimator read it) was
    admitted (:func:`synth.admitted.admits_prefix`, exactly; ``None`` after a history cut).
    Returns why not (or ``None``) and the exact ``assumption_held``."""
    from synth.admitted import admits_ball, admits_prefix

    past_u = np.array(cert["past_u"], float).reshape(-1, system.n_u)
    past_w = np.array(cert["past_w"], float).reshape(-1, system.n_w)
    hp = len(past_u)
    problem = window_problem(system, spec, H, sc.eps, cert["x_start"], past_u, past_w)
    assumption = spec.window_assumption(system, hp, H)
    try:
        if not admits_ball(problem, assumption, Fraction(repr(ASSUME_WIDTH)), free_from=hp):
            return (f"nearly vacuous: the window's assumption admits no disturbance ball of "
                    f"radius {ASSUME_WIDTH:g}, so the step does not count as certified"), None
        w, cut = seen[k]
        held = None if cut or assumption is None else admits_prefix(
            problem, assumption,
            {(n, hp): exact_value(float(w[i])) for i, n in enumerate(system.disturbances)},
            tol=Fraction(repr(ADMIT_TOL)))
    except SolverTimeout as exc:
        return f"undecided: {exc}", None
    if assumption is None:
        held = None
    recorded = rec.get("assumption_held", "(missing)")
    if recorded is not held:
        return (f"the record says assumption_held {_short(repr(recorded))}, the executed "
                f"disturbance gives {held!r}"), held
    return None, held


def _check_step(k, verdict, cert, u, states, us, system, spec, H, sc, tail) -> str | None:
    """``None`` when step ``k``'s certificate holds, else why not."""
    if not isinstance(cert, dict):
        return "no certificate recorded for a certified verdict"
    where = f"certificates.jsonl line {k + 1} (step {k})"
    try:
        x_start = np.array([_num(v, where) for v in cert["x_start"]], float)
        past_u = np.array([[_num(v, where) for v in r] for r in cert["past_u"]],
                          float).reshape(-1, system.n_u)
        past_w = np.array([[_num(v, where) for v in r] for r in cert["past_w"]],
                          float).reshape(-1, system.n_w)
    except (KeyError, TypeError, ValueError) as exc:
        return f"malformed window: {exc}"
    hp = len(past_u)
    if x_start.shape != (system.n_x,):
        return f"malformed window: x_start has {x_start.size} entries, not {system.n_x}"
    if hp > k or not np.array_equal(x_start, states[k - hp]):
        return f"the window starts at {x_start.tolist()}, not at the recorded state {k - hp}"
    if not np.array_equal(past_u[:, 0], np.array(us[k - hp:k])):
        return "the window's past inputs are not the executed ones"
    x = x_start
    for t in range(hp):
        x = system.A @ x + system.B @ past_u[t] + system.C @ past_w[t] + system.c
        if np.max(np.abs(x - states[k - hp + t + 1])) > \
                float(TRANSITION_TOL) * (1 + np.max(np.abs(x))):
            return f"the window's past disturbances do not reproduce recorded state {k-hp+t+1}"
    problem = window_problem(system, spec, H, sc.eps, x_start, past_u, past_w)
    assumption = spec.window_assumption(system, hp, H)
    if (cert.get("strategy") is not None) != (verdict == "reactive"):
        return ("a reactive step's certificate is an affine strategy, a dominant or shifted "
                "step's a plan: this one is not its verdict's")
    strategy, depth = cert.get("strategy"), cert.get("depth")
    if isinstance(strategy, dict) and "tree" in strategy:
        return _check_tree(strategy, depth, problem, assumption, u, past_w, where,
                           cert.get("assumption_satisfiable"))
    if strategy is not None:
        if depth != 0:
            return (f"the record says depth {_short(repr(depth))}, an affine strategy (v, K) "
                    "has depth 0")
        return _check_strategy(strategy, problem, assumption, u, past_w, where,
                               cert.get("assumption_satisfiable"))
    if depth is not None:
        return f"the record says depth {_short(repr(depth))}, a plan has none (null)"
    rows = cert.get("controls")
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        return "malformed plan: controls must be a list of rows"
    controls = [tuple(parse_rational(v, f"{where} controls") for v in row) for row in rows]
    if len(controls) != problem.horizon or any(len(r) != system.n_u for r in controls):
        return f"the plan has {len(controls)} rows, the window {problem.horizon}"
    if controls[:hp] != [tuple(exact_value(v) for v in r) for r in past_u]:
        return "the plan's past rows are not the executed inputs"
    if controls[hp][0] != exact_value(u):
        return (f"the applied input {u!r} is not the certified first input "
                f"{controls[hp][0]} (exactly)")
    if tail and controls[hp + H:] != tail:
        return "the plan's look-ahead is not the spec's tail"
    return _proof(lambda: certify(problem, controls, assumption),
                  "synth.exact.certify refutes the plan", cert.get("assumption_satisfiable"))


def _num(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {_short(repr(v))}")
    return float(v)


def _proof(check, refuted: str, recorded) -> str | None:
    """``None`` when the exact check ``check() -> (won, assumption satisfiable)`` holds, is
    not vacuous and agrees with the record's ``assumption_satisfiable`` (``recorded``), else
    why not (``refuted`` when it does not win)."""
    try:
        won, sat = check()
    except SolverTimeout as exc:
        return f"undecided: {exc}"
    if not won:
        return refuted
    if sat is False:
        return "vacuous: the window's assumption cannot hold"
    if recorded is not sat:
        return (f"the record says assumption_satisfiable {recorded!r}, the exact check "
                f"{sat!r}")
    return None


def _check_strategy(data, problem, assumption, u, past_w, where, recorded) -> str | None:
    """A reactive step: the affine causal strategy's move at the first planned step (the
    past disturbances known) is the applied float, and synth.exact.certify_affine proves it
    over the window (u in U and phi for every w, the assumption satisfiable)."""
    from synth.exact import certify_affine

    hp = len(past_w)
    try:
        v = [[parse_rational(c, f"{where} strategy v") for c in row] for row in data["v"]]
        K = [[[parse_rational(g, f"{where} strategy K") for g in r] for r in Kk]
             for Kk in data["K"]]
        w_seen = [exact_value(float(c)) for row in past_w for c in row]
        move = [v[hp][i] + sum((g * c for g, c in zip(K[hp][i], w_seen, strict=True)),
                               Fraction(0)) for i in range(len(v[hp]))]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        return f"malformed strategy: {exc}"
    if move[0] != exact_value(u):
        return (f"the applied input {u!r} is not the strategy's first move {move[0]} "
                "(exactly)")
    try:
        return _proof(lambda: certify_affine(problem, v, K, assumption),
                      "synth.exact.certify_affine refutes the strategy", recorded)
    except ProblemError as exc:
        return f"malformed strategy: {exc}"


def _tree_of(data, horizon: int, where: str):
    """A tree of affine nodes from its certificate JSON (:func:`mpc.strategy.tree_json`:
    every number an exact rational string), its shape bounded before anything is built: at
    most ``horizon`` levels and ``2**MAX_DEPTH`` paths. ValueError says what is wrong."""
    from synth.solvers.affine import MAX_DEPTH
    from synth.trees import Branch, DecisionTree

    def nums(xs, what):
        if not isinstance(xs, list):
            raise ValueError(f"{what} must be a list of exact rationals, got "
                             f"{_short(repr(xs))}")
        return tuple(parse_rational(x, f"{where} tree {what}") for x in xs)

    leaves = [0]

    def node(d, t):
        if not isinstance(d, dict) or not {"u", "branches"} <= set(d) or \
                set(d) - {"u", "gain", "branches"}:
            raise ValueError(f"a tree node at step {t} must be an object with keys 'u', "
                             "'branches' and optionally 'gain'")
        if t >= horizon:
            raise ValueError(f"the tree is deeper than the window's {horizon} steps")
        gain = d.get("gain")
        if gain is not None:
            if not isinstance(gain, list):
                raise ValueError(f"the gain of a node at step {t} must be a list of rows")
            gain = tuple(nums(r, "gain") for r in gain)
        if not isinstance(d["branches"], list):
            raise ValueError(f"the branches of a node at step {t} must be a list")
        if not d["branches"]:
            leaves[0] += 1
            if leaves[0] > 2 ** MAX_DEPTH:
                raise ValueError(f"the tree has more than 2**{MAX_DEPTH} paths")
        branches = []
        for b in d["branches"]:
            if not isinstance(b, dict) or set(b) != {"lo", "hi", "child"}:
                raise ValueError("a branch must be an object with keys 'lo', 'hi', 'child'")
            branches.append(Branch(nums(b["lo"], "lo"), nums(b["hi"], "hi"),
                                   node(b["child"], t + 1)))
        return DecisionTree(nums(d["u"], "u"), tuple(branches), gain)

    return node(data, 0)


def _check_tree(data, depth, problem, assumption, u, past_w, where, recorded) -> str | None:
    """A reactive step that played a tree of affine nodes: the recorded ``depth`` is the
    tree's (``2**depth`` paths), its move at the first planned step (following the recorded
    past disturbances through the one-point cells of the executed steps) is the applied
    float, and the tree wins path by path -- :func:`synth.exact.verify_affine_tree`: the
    shape, each node's cells covering its step's set, and on every path the path's affine
    nodes against the disturbances of its closed cells (``u`` in U and ``phi`` for every
    such ``w``), exactly -- and some path's cells hold a disturbance sequence meeting the
    window's assumption (:func:`synth.exact.certify_affine` on the window restricted to the
    path), as the record says."""
    from mpc.strategy import path_problem, path_rows, tree_depth, tree_move, tree_paths
    from synth.errors import InputError, SynthError
    from synth.exact import certify_affine, verify_affine_tree

    if set(data) != {"tree"}:
        return "malformed strategy: a tree strategy is {\"tree\": node} and nothing else"
    try:
        tree = _tree_of(data["tree"], problem.horizon, where)
        move = tree_move(tree, past_w)
        got_depth = tree_depth(tree)
    except (ValueError, TypeError, InputError, SynthError) as exc:
        return f"malformed strategy: {exc}"
    if isinstance(depth, bool) or depth != got_depth:
        return (f"the record says depth {_short(repr(depth))}, the tree has depth {got_depth} "
                f"({tree.leaves} paths)")
    if move[0] != exact_value(u):
        return (f"the applied input {u!r} is not the tree's first move "
                f"{', '.join(str(m) for m in move)} (exactly)")
    reason: list[str] = []
    try:
        if not verify_affine_tree(problem, tree, reason=reason):
            return f"synth.exact.verify_affine_tree refutes the tree: {reason[0]}"
        sat = None
        if assumption is not None:
            sat = False
            for nodes, cells in tree_paths(tree):
                pp = path_problem(problem, cells)
                if pp is not None and certify_affine(pp, *path_rows(nodes, problem.n_w),
                                                     assumption)[1]:
                    sat = True
                    break
    except SolverTimeout as exc:
        return f"undecided: {exc}"
    except (ProblemError, SynthError) as exc:
        return f"malformed strategy: {exc}"
    if sat is False:
        return "vacuous: the window's assumption cannot hold"
    if recorded is not sat:
        return f"the record says assumption_satisfiable {recorded!r}, the exact check {sat!r}"
    return None


# ------------------------------------------------------------------- the outcome


def robustness_so_far(phi, states, u, w) -> np.ndarray:
    """``min`` over executed ``t <= k + 1`` of ``rho(phi, t)`` for ``k = 0..N-1`` (the run's
    ``robustness_so_far`` column, re-derived by the definition in
    :mod:`scenarios.episode`): instances whose reads do not fit in the run carry the last
    decided minimum, ``+inf`` before any is decided."""
    from scenarios.episode import robustness_per_step

    n = len(u)
    if n == 0:
        return np.zeros(0)
    rho = np.minimum.accumulate(robustness_per_step(phi, states, u, w))
    out = np.full(n + 1, np.inf)
    out[:len(rho)] = rho[:n + 1]
    if 0 < len(rho) <= n:
        out[len(rho):] = rho[-1]
    return out[1:]


def _outcome(report: AuditReport, sc, traj: _Trajectory, summary: dict, kind: str,
             certs) -> None:
    """Re-derive the outcome from the recorded states and compare it with summary.json and
    the trajectory's columns (module docstring, 4)."""
    spec = sc.spec()
    n, states = traj.n, traj.states
    rho = robustness_so_far(spec.phi, states, traj.u, traj.w)
    bad = [k for k in range(n) if rho[k] != traj.rho[k]]
    if bad:
        k = bad[0]
        report.fail(f"trajectory.csv step {k}: robustness_so_far is {traj.rho[k]!r}, the "
                    f"recorded states give {float(rho[k])!r} ({len(bad)} step(s) differ)")
    gaps = states[:, 0]
    early = [k for k in range(n) if gaps[k] <= 0]
    if early:
        report.fail(f"step {early[0]}: the recorded gap is {gaps[early[0]]!r} <= 0 (a "
                    "collision), but the run goes on")
    collided = bool(gaps[-1] <= 0)
    if summary.get("collided") is True and not collided and sc.cut_in_time >= 0:
        collided = True  # the cut-in car can hit the ego while the gap is the old lead's
    if n > sc.steps:
        report.fail(f"trajectory.csv has {n} steps, more than the config's {sc.steps}")
    elif not collided and n != sc.steps:
        report.fail(f"trajectory.csv has {n} steps, the config {sc.steps}, and no collision "
                    "ends the run early")
    robustness = float(rho[-1]) if n else math.inf
    verdict_counts = {str(v): traj.verdicts.count(v) for v in (*VERDICTS, IDM_VERDICT,
                                                                  USER_VERDICT)
                      if v in traj.verdicts or v in VERDICTS}
    clock = [r.get("clock_bound") is True for r in certs] if certs is not None else []
    expect = {
        "scenario": sc.name,
        "collided": collided,
        "min_gap": float(np.min(gaps)),
        "robustness": robustness,
        "satisfied": bool(robustness >= 0 and not collided),
        "steps": n,
        "feasible_start": not (n and traj.verdicts[0] == "fallback"),
        "verdicts": verdict_counts,
        "oracle_calls": int(sum(traj.calls)),
        "final_speed": float(states[-1, 1]),
        "mean_speed": float(np.mean(states[:, 1])),
        "certified": kind == "rhc",
        "certified_steps": sum(1 for r in certs or () if r.get("certificate") is not None),
        "assumption_broken_steps": [k for k, r in enumerate(certs or ())
                                    if r.get("assumption_held") is False],
        "reproducible": not any(clock),
        "phi": sc.phi_text,
    }
    if kind == "rhc":
        expect["controller"] = "rhc"
    if kind in ("rhc", IDM_VERDICT):
        expect["controller_kind"] = kind
    else:
        expect["controller_kind"] = "user"
        ctrl = summary.get("controller")
        if not (isinstance(ctrl, str) and ":" in ctrl):
            report.fail(f"summary.json: controller {_short(repr(ctrl))} is not user code "
                        "(module:attr), but trajectory.csv's verdicts are 'user'")
    if kind == IDM_VERDICT:
        expect["controller"] = "idm"
    adv = summary.get("adversary")
    if not isinstance(adv, str):
        report.fail(f"summary.json: adversary {_short(repr(adv))} is not a name")
    else:
        expect["adversary_kind"] = "user" if ":" in adv else "bundled"
    if traj.latency is not None:
        lat = np.array(traj.latency)
        expect["step_latency_ms"] = {
            "median": float(np.median(lat)) if n else 0.0,
            "p95": float(np.percentile(lat, 95)) if n else 0.0,
            "max": float(np.max(lat)) if n else 0.0}
    cut = summary.get("cut_in_step")
    if cut is not None and not _cut_in_range(sc, summary):
        report.fail(f"summary.json: cut_in_step {_short(repr(cut))}, but the scenario has no "
                    "cut-in then (cut_in_time, the seed's lane change)")
    elif cut is not None and cut <= n:
        expect["cut_in_time"] = float(np.arange(n + 1)[cut] * sc.period)
    elif cut is not None:
        report.fail(f"summary.json: cut_in_step {cut} is after the run's {n} steps")
    else:
        expect["cut_in_time"] = None
    if not isinstance(summary.get("seed"), int) or isinstance(summary.get("seed"), bool):
        report.fail(f"summary.json: seed {_short(repr(summary.get('seed')))} is not an integer")
    if summary.get("config") != sc.to_dict():
        report.fail("summary.json: config is not a scenario's own settings (as written by "
                    "the run)")
    for key, want in expect.items():
        got = summary.get(key, "(missing)")
        if not _same(got, want):
            report.fail(f"summary.json: {key} is {_short(repr(got))}, the recorded run gives "
                        f"{_short(repr(want))}")
    text = summary.get("reproducibility")
    if not isinstance(text, str) or text.startswith("deterministic") != (not any(clock)):
        report.fail(f"summary.json: reproducibility {_short(repr(text))} disagrees with the "
                    "records' clock_bound flags")
    report.checked.append(
        f"the outcome re-derived from the recorded states: collided {collided}, min gap "
        f"{float(np.min(gaps)):.6g} m, robustness {robustness:.6g} per step and overall, "
        f"verdicts {verdict_counts}, against summary.json and trajectory.csv")


def _same(got, want) -> bool:
    """Equal as written: floats exactly, bools as bools (``1 == True`` is not agreement)."""
    if isinstance(want, bool) or isinstance(got, bool):
        return type(got) is type(want) and got == want
    if isinstance(want, dict):
        return isinstance(got, dict) and set(got) == set(want) and \
            all(_same(got[k], want[k]) for k in want)
    if isinstance(want, float):
        return isinstance(got, (int, float)) and not isinstance(got, bool) and \
            (got == want or (math.isnan(want) and math.isnan(got)))
    return type(got) is type(want) and got == want
