"""Hostile input (issue 13): every case ends in a typed error naming the key, file or flag --
exit status 2 and one line on stderr for the CLI -- never a traceback, a hang or silence.

The CLI runs in-process (``scripts.cli.main``); nothing here runs more than a couple of steps
of an episode.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import synth
from scripts.cli import main
from synth.errors import InputError, InputTypeError, ProblemError, SynthError
from synth.systems import LinearSystem

GAMES = Path(__file__).resolve().parents[2] / "scenarios" / "games"
CAR = GAMES / "car_following.toml"
REACTIVE = str(GAMES / "rps_reactive.toml")
BASE = CAR.read_text()


def variant(tmp_path, name: str, extra: str = "", **subs) -> str:
    """The car-following problem file with ``key = value`` lines replaced (first match)."""
    text = BASE
    for k, v in subs.items():
        text, n = re.subn(rf"^{k} = .*$", f"{k} = {v}", text, count=1, flags=re.M)
        assert n == 1, k
    path = tmp_path / f"{name}.toml"
    path.write_text(text + extra)
    return str(path)


def cli_error(capsys, argv) -> str:
    """Run the CLI, expect exit 2 and a one-line error (no traceback); return the line."""
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rhsim {argv[0]}: error: ")
    return lines[0]


# ============================================================================ rhsim solve: files

FILES = [
    # (name, substitutions, extra text, phrases the message must hold)
    ("A near 1e308", dict(A="[[1e308, -0.2, 0.2], [0, 1, 0], [0, 0, 1]]"), "",
     ["[system.A]", "too large", "1e+09"]),
    ("bound near 1e308", dict(a="[-1e308, 1e308]"), "", ["[bounds.a]", "too large"]),
    ("literal 1e400", dict(formula='"G[1,10](gap >= 1e400)"'), "",
     ["[spec.formula]", "too large"]),
    ("eps 1e-12", dict(eps="1e-12"), "", ["[synth.eps]", "1e-06"]),
    ("eps as a string", dict(eps='"0.1"'), "", ["[synth.eps]", "string"]),
    ("A entry as a string", dict(A='[["1", -0.2, 0.2], [0, 1, 0], [0, 0, 1]]'), "",
     ["[system.A]", "string"]),
    ("huge window", dict(formula='"G[1,99999999999999999999](gap >= 5)"'), "",
     ["[spec.formula]", "limit of 1000000"]),
    ("window past the horizon", dict(formula='"G[0,5] F[0,100000](true)"'), "",
     ["[spec.formula]", "past the horizon"]),
    ("horizon 1e6", dict(horizon="1000000"), "", ["[spec.horizon]", "limit of 200"]),
    ("horizon a float", dict(horizon="10.0"), "", ["[spec.horizon]", "integer"]),
    ("method bogus", {}, 'method = "bogus"\n', ["[synth.method]", "eps-cegis"]),
    ("game bogus", {}, 'game = "bogus"\n', ["[synth.game]", "reactive"]),
    ("timeout -1", {}, "timeout = -1\n", ["[synth.timeout]", "> 0"]),
    ("timeout a string", {}, 'timeout = "5"\n', ["[synth.timeout]", "number"]),
    ("reactive with a method", {}, 'game = "reactive"\nmethod = "naive"\n',
     ["[synth.method]", "reactive"]),
    ("states not a list", dict(states="3"), "", ["[system.states]", "list of names"]),
    ("bounds not a list", dict(a='"wide"'), "", ["[bounds.a]"]),
    ("unstable growth", dict(A="[[1e3, 0, 0], [0, 1, 0], [0, 0, 1]]", horizon="40",
                              formula='"G[1,40](gap >= 5)"'), "",
     ["[system.A]", "grow past 1e+100"]),
    # bad objectives (issue 18): not convex, unknown names, NaN weights, empty, wrong type
    *((f"objective {text}", {}, f"\n[objective]\nminimize = {text}\n",
       ["[objective.minimize]", *words]) for text, words in [
        ('"abs(v)*abs(a)"', ["not convex", "abs(linear)"]),
        ('"-abs(v)"', ["not convex", "negative weight", "nonnegative multiples"]),
        ('"abs(speed)"', ["unknown name 'speed'", "state (gap, v, vl)", "input (a)"]),
        ('"abs(al)"', ["'al' is a disturbance", "nominal"]),
        ('"nan*abs(v)"', ["'nan' is not a finite number"]),
        ('"inf + abs(v)"', ["'inf' is not a finite number"]),
        ('""', ["empty objective", "abs(v - 25) + 0.1*abs(a)"]),
        ('"v^2"', ["powers are not supported"]),
        ('"max(v, a)"', ["unknown function 'max'"]),
        ("3", ["must be text such as", "got 3 (an integer)"]),
        ('["abs(v)"]', ["must be text such as", "(a list)"]),
    ]),
    ("objective nominal outside W", {},
     '\n[objective]\nminimize = "abs(v)"\nnominal = { al = 10 }\n',
     ["[objective", "nominal"]),
    ("objective unknown key", {}, '\n[objective]\nminimise = "abs(v)"\n',
     ["[objective.minimise]", "expected minimize"]),
]


@pytest.mark.parametrize("name, subs, extra, phrases", FILES, ids=[f[0] for f in FILES])
def test_solve_bad_file(tmp_path, capsys, name, subs, extra, phrases):
    path = variant(tmp_path, "p", extra, **subs)
    line = cli_error(capsys, ["solve", path])
    assert path in line
    for p in phrases:
        assert p in line, (p, line)


@pytest.mark.parametrize("content, phrase", [
    (b"\xff\xfe\x00\x01binary", "binary"),
    ("x = 1\n# caf\xe9\n".encode("latin-1"), "not UTF-8"),
])
def test_solve_non_text_file(tmp_path, capsys, content, phrase):
    path = tmp_path / "bin.toml"
    path.write_bytes(content)
    assert phrase in cli_error(capsys, ["solve", str(path)])


def test_solve_dev_zero_is_refused_without_reading_it_all(capsys):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    assert "too large" in cli_error(capsys, ["solve", "/dev/zero"])


def test_solve_directory(tmp_path, capsys):
    assert "directory" in cli_error(capsys, ["solve", str(tmp_path)])


# ============================================================================ rhsim solve: flags

FLAGS = [
    (["--timeout", "nan"], "--timeout"),
    (["--timeout", "inf"], "--timeout"),
    (["--timeout", "-3"], "--timeout"),
    (["--eps", "1e-12"], "--eps"),
    (["--eps", "nan"], "--eps"),
    (["--tree-png", "t.png"], "--tree-png: only game 'reactive'"),
    (["--game", "reactive", "--method", "naive"], "--method: game 'reactive'"),
    (["--game", "reactive", "--tree-png", "tree.nope"], "--tree-png"),
    (["--game", "reactive", "--tree-png", ""], "--tree-png"),
]


@pytest.mark.parametrize("flags, phrase", FLAGS, ids=[" ".join(f[0]) for f in FLAGS])
def test_solve_bad_flags(tmp_path, capsys, monkeypatch, flags, phrase):
    monkeypatch.chdir(tmp_path)
    line = cli_error(capsys, ["solve", REACTIVE, *flags])
    assert phrase in line, line
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_solve_uses_the_file_synth_section(tmp_path, capsys):
    path = variant(tmp_path, "m", 'method = "z3-direct"\ntimeout = 30\n')
    assert main(["solve", path, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "z3-direct"
    assert main(["solve", path, "--json", "--method", "eps-cegis"]) == 0  # the flag wins
    assert json.loads(capsys.readouterr().out)["method"] == "eps-cegis"


def test_solve_tree_png_into_a_directory(tmp_path, capsys):
    assert main(["solve", REACTIVE, "--game", "reactive", "--tree-png", str(tmp_path)]) == 0
    assert (tmp_path / "tree.png").is_file()


def test_timeout_bounds_the_encoding(tmp_path, capsys):
    import time

    path = variant(tmp_path, "h", horizon="120", formula='"G[1,120](vl >= 0) -> '
                   'G[1,120](gap >= 5 & v >= 0 & v <= 40)"')
    t0 = time.perf_counter()
    assert main(["solve", path, "--timeout", "0.5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "unknown"
    assert time.perf_counter() - t0 < 15


# ============================================================================ rhsim run

RUN = [
    (["--seed", "-1"], "--seed"),
    (["--out", ""], "--out"),
    (["--set", "policy_frequency=0"], "[policy_frequency]"),
    (["--set", "simulation_frequency=7"], "[simulation_frequency]"),
    (["--set", "cut_in_window=-1"], "[cut_in_window]"),
    (["--set", "d_safe=-5"], "[d_safe]"),
    (["--set", "v_max=-1"], "[v_max]"),
    (["--set", "v_cap=0"], "[v_cap]"),
    (["--set", "gap0=1e308"], "[gap0]"),
    (["--set", "gap0=nan"], "[gap0]"),
    (["--set", "horizon=1000000"], "[horizon]"),
    (["--set", "steps=99999999999999999999"], "[steps]"),
    (["--set", "eps=1e-12"], "[eps]"),
    (["--eps", "1e-12"], "[eps]"),
    (["--set", "budget=0"], "[budget]"),
    (["--set", "max_calls=0"], "[max_calls]"),
    (["--set", "method=bogus"], "[method]"),
    (["--set", "adversary=bogus"], "[adversary]"),
    (["--set", "v_target=50"], "[v_target]"),
    (["--set", "ego_speed0=100"], "[ego_speed0]"),
    # bad objectives (issue 18), named by their key
    (["--set", "objective=abs(v)*abs(a)"], "[objective]: not convex"),
    (["--set", "objective=-abs(v)"], "[objective]: not convex"),
    (["--set", "objective=abs(speed)"], "[objective]: unknown name 'speed'"),
    (["--set", "objective=abs(al)"], "[objective]: 'al' is a disturbance"),
    (["--set", "objective=nan*abs(v)"], "[objective]: 'nan' is not a finite number"),
    (["--set", "objective=abs(v"], "[objective]: expected ')'"),
    (["--set", "objective=v <= 3"], "[objective]: expected '+'"),
    (["--set", "gap0="], "the value of 'gap0' is empty"),
    (["--set", "al_min=0", "--set", "al_max=0"], "[al_min]: al_min (0 m/s^2) must be < al_max"),
    (["--set", "policy_frequency=1000", "--set", "simulation_frequency=1000"],
     "[policy_frequency]: a window of the loop would span 5844 steps"),
    (["--set", "name=../x"], "[name]"),
]


@pytest.mark.parametrize("flags, phrase", RUN, ids=[" ".join(f[0]) for f in RUN])
def test_run_bad_input(tmp_path, capsys, monkeypatch, flags, phrase):
    monkeypatch.chdir(tmp_path)
    line = cli_error(capsys, ["run", "follow", "--controller", "idm", *flags])
    assert phrase in line, line
    assert not (tmp_path / "runs").exists()  # checked before any episode or file


@pytest.mark.parametrize("value, phrase", [
    ("3", "expected a str"), ('"-abs(v)"', "not convex"),
    ('"abs(speed)"', "unknown name 'speed'"), ('"nan*abs(v)"', "not a finite number"),
])
def test_run_scenario_file_bad_objective(tmp_path, capsys, monkeypatch, value, phrase):
    """A scenario file's [objective] minimize: the same one-line errors as --set."""
    monkeypatch.chdir(tmp_path)
    follow = Path(__file__).resolve().parents[2] / "scenarios" / "bundled" / "follow.toml"
    text = re.sub(r"^\[objective\].*?(?=^\[|\Z)", "", follow.read_text(), flags=re.M | re.S)
    path = tmp_path / "s.toml"
    path.write_text(text + f"\n[objective]\nminimize = {value}\n")
    line = cli_error(capsys, ["run", str(path), "--controller", "idm"])
    assert "[objective.minimize]" in line and phrase in line, line
    assert not (tmp_path / "runs").exists()


def test_run_unusable_out_is_reported_before_the_episode(tmp_path, capsys, monkeypatch):
    import scenarios.episode as episode

    def boom(*a, **k):
        raise AssertionError("the episode must not start")

    monkeypatch.setattr(episode, "run_episode", boom)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "--out" in cli_error(capsys, ["run", "follow", "--out", str(blocker / "sub")])
    assert "--out" in cli_error(capsys, ["run", "follow", "--out", str(blocker)])


# ============================================================================ rhsim plot


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run") / "r"
    assert main(["run", "follow", "--controller", "idm", "--set", "steps=2", "--out", str(d)]) == 0
    return d


def _copy(run_dir, tmp_path):
    d = tmp_path / "copy"
    d.mkdir()
    for f in ("summary.json", "trajectory.csv"):
        (d / f).write_bytes((run_dir / f).read_bytes())
    return d


@pytest.mark.parametrize("change, phrase", [
    (lambda s: {**s, "config": [1, 2]}, '"config" must be a JSON object'),
    (lambda s: {**s, "config": {**s["config"], "d_safe": "five"}}, "config.d_safe"),
    (lambda s: {**s, "robustness": "high"}, '"robustness"'),
    (lambda s: [s], "JSON object"),
])
def test_plot_bad_summary(run_dir, tmp_path, capsys, change, phrase):
    d = _copy(run_dir, tmp_path)
    s = json.loads((d / "summary.json").read_text())
    (d / "summary.json").write_text(json.dumps(change(s)))
    assert phrase in cli_error(capsys, ["plot", str(d)])


def test_plot_non_utf8_trajectory(run_dir, tmp_path, capsys):
    d = _copy(run_dir, tmp_path)
    (d / "trajectory.csv").write_bytes(b"k,time\n\xff\xfe,1\n")
    assert "trajectory.csv" in cli_error(capsys, ["plot", str(d)])


def test_plot_out_extension_and_directory(run_dir, tmp_path, capsys):
    d = _copy(run_dir, tmp_path)
    assert "--out" in cli_error(capsys, ["plot", str(d), "--out", str(tmp_path / "f.nope")])
    target = tmp_path / "figs"
    target.mkdir()
    assert main(["plot", str(d), "--out", str(target)]) == 0
    written = capsys.readouterr().out.strip().removeprefix("wrote ")
    assert Path(written) == target / "trajectory.png" and Path(written).is_file()


# ============================================================================ rhsim sweep

SWEEP = [
    (["--seeds=-3:-1"], "--seeds"),
    (["--seeds", "0:1000000000"], "limit of 100000"),
    (["--set", "d_safe=-5"], "[d_safe]"),
    (["--grid", "horizon=5,1000000"], "[horizon]"),
    (["--out", ""], "--out"),
]


@pytest.mark.parametrize("flags, phrase", SWEEP, ids=[" ".join(f[0]) for f in SWEEP])
def test_sweep_bad_input(tmp_path, capsys, monkeypatch, flags, phrase):
    monkeypatch.chdir(tmp_path)
    line = cli_error(capsys, ["sweep", "follow", "--controller", "idm", "--quiet",
                              "--workers", "1", *flags])
    assert phrase in line, line
    assert not (tmp_path / "runs").exists()


def test_sweep_resume_reruns_a_corrupted_ok_row(tmp_path, capsys):
    out = tmp_path / "sw"
    argv = ["sweep", "follow", "--seeds", "0:2", "--controller", "idm", "--set", "steps=2",
            "--workers", "1", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    path = out / "results.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[1].split(",")
    cells[header.index("min_gap")] = "garbage"
    path.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    capsys.readouterr()
    assert main(argv) == 0
    assert "1 run, 1 already done" in capsys.readouterr().out
    assert "garbage" not in path.read_text()


# ============================================================================ Python API


def car_problem(**kw):
    car = LinearSystem(A=[[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]], B=[[-1 / 75], [0.2], [0]],
                       C=[[1 / 75], [0], [0.2]], states=["gap", "v", "vl"], inputs=["a"],
                       disturbances=["al"])
    args = dict(system=car, x0=[30, 20, 20], bounds={"a": [-6, 3], "al": [-6, 3]},
                formula="G[1,10](vl >= 0) -> G[1,10](gap >= 5 & v >= 0 & v <= 40)",
                horizon=10, eps=0.1)
    args.update(kw)
    return synth.Problem(**args)


def test_api_robustness_takes_text_and_refuses_other_types():
    assert synth.robustness("G[0,2](x >= 1)", {"x": [3.0, 2, 4, 5]}) == 1.0
    with pytest.raises(InputTypeError):
        synth.robustness(42, {"x": [1.0]})


@pytest.mark.parametrize("call, exc", [
    (lambda: car_problem(system=None), TypeError),
    (lambda: car_problem(horizon=2.5), TypeError),
    (lambda: car_problem(horizon=10**6), ValueError),
    (lambda: car_problem(x0=None), TypeError),
    (lambda: car_problem(bounds=None), TypeError),
    (lambda: car_problem(eps=1e-12), ValueError),
    (lambda: car_problem(formula="G[0,100000000000](gap >= 5)"), ValueError),
    (lambda: car_problem(formula="F[0,5] G[0, 100000](true)"), ValueError),
    (lambda: synth.Problem.from_dict(None), TypeError),
    (lambda: synth.Problem.from_dict([1, 2]), TypeError),
    (lambda: synth.solve(None), TypeError),
    (lambda: synth.solve(car_problem(), method="bogus"), ValueError),
    (lambda: synth.solve(car_problem(), timeout_s=float("nan")), ValueError),
    (lambda: synth.solve(car_problem(), timeout_s=float("inf")), ValueError),
    (lambda: synth.solve(car_problem(), eps=1e-12), ValueError),
    (lambda: synth.EpsCegisOptions(max_calls=1.5), TypeError),
    (lambda: synth.G(1.5, 2, synth.parse("x >= 0")), TypeError),
    (lambda: synth.G(3, 2, synth.parse("x >= 0")), ValueError),
    (lambda: synth.parse(None), TypeError),
    (lambda: synth.parse("x >= 1e400"), ValueError),
])
def test_api_bad_input_is_a_typed_error(call, exc):
    with pytest.raises(exc) as info:
        call()
    assert isinstance(info.value, SynthError)
    assert isinstance(info.value, ValueError)  # every bad-input error is a ValueError


def test_api_accepts_numpy_horizon_and_bounds():
    p = car_problem(horizon=np.int64(10), bounds={"a": np.array([-6, 3]),
                                                  "al": np.array([-6.0, 3.0])},
                    x0=np.array([30.0, 20, 20]))
    assert p.horizon == 10 and isinstance(p.horizon, int)
    assert synth.solve(p, timeout_s=30).verdict == "dominant"


def test_api_rhc_config_errors_are_value_errors():
    from mpc.loop import RHCConfig

    with pytest.raises(ValueError):
        RHCConfig(horizon=0)


# ============================================================================ fuzz


_VALUES = st.one_of(
    st.integers(-10**30, 10**30), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.booleans(), st.none(), st.lists(st.integers(-3, 3), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _good_dict():
    import tomllib

    return tomllib.loads(BASE)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(section=st.sampled_from(["system", "bounds", "spec", "synth"]), data=st.data())
def test_fuzz_problem_dicts(section, data):
    d = _good_dict()
    key = data.draw(st.sampled_from(sorted(d[section]) + ["method", "game", "timeout"]))
    if section != "synth" and key in ("method", "game", "timeout"):
        key = sorted(d[section])[0]
    d[section][key] = data.draw(_VALUES)
    try:
        synth.Problem.from_dict(d, source="fuzz.toml")
    except (ProblemError, InputError):
        pass


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(["steps", "horizon", "eps", "gap0", "d_safe", "v_max", "v_cap",
                            "policy_frequency", "simulation_frequency", "cut_in_window",
                            "budget", "max_calls", "reactive", "method", "a_min"]),
       value=st.one_of(st.integers(-10**25, 10**25).map(str),
                       st.floats(allow_nan=True, allow_infinity=True).map(repr),
                       st.text(min_size=1, max_size=6)))
def test_fuzz_scenario_settings(key, value):
    from scenarios.library import get_scenario

    try:
        get_scenario("follow").with_settings({key: value})
    except ProblemError:
        pass


def test_an_empty_objective_turns_the_bundled_one_off():
    """``--set objective=`` is the one way to run a bundled scenario without its objective:
    the empty text is the setting's "none" (scenarios.library), not a malformed item."""
    from scenarios.library import get_scenario
    from scripts.cli.run import parse_settings

    sc = get_scenario("follow")
    assert sc.objective and sc.spec().objective is not None
    off = sc.with_settings(parse_settings(["objective="]))
    assert off.objective == "" and off.spec().objective is None

# ============================================================================ user code (issue 19)
#
# Every way out of a user controller or adversary is caught and reported on one line: at
# import or while it is built (before the episode) exit 2; during the episode exit 1, the
# steps it ran written as a run whose summary says failed. Tiny modules written per test;
# the plant is the model and runs are 4 steps.

USER = ["--steps", "4", "--horizon", "3", "--set", "plant=model"]

#: (case, module source, exit status, steps kept (None: no run), phrases of the error line)
USER_CASES = [
    ("exit 3 at import", "import sys\nsys.exit(3)\n", 2, None,
     ["importing", "called sys.exit(3)"]),
    ("exit 0 at import", "import sys\nsys.exit(0)\n", 2, None, ["called sys.exit(0)"]),
    ("raise at import", "x = 1\nraise ValueError('bad module')\n", 2, None,
     ["importing", "raised ValueError: bad module", "c.py:2)"]),
    ("exit 0 in __init__", "import sys\nclass C:\n    def __init__(self):\n        sys.exit(0)\n"
     "    def act(self, obs):\n        return 0.0\n", 2, None, ["building 'C'", "sys.exit(0)"]),
    ("exit 0 in act", "import sys\nclass C:\n    k = 0\n    def act(self, obs):\n"
     "        C.k += 1\n        if C.k == 3:\n            sys.exit(0)\n        return -1.0\n",
     1, 2, ["act() called sys.exit(0)"]),
    ("exit 3 in act", "import sys\nclass C:\n    def act(self, obs):\n        sys.exit(3)\n",
     1, 0, ["act() called sys.exit(3)"]),
    ("raise in act", "class C:\n    k = 0\n    def act(self, obs):\n        C.k += 1\n"
     "        if C.k == 2:\n            return 1 / 0\n        return -1.0\n", 1, 1,
     ["act() raised ZeroDivisionError: division by zero", "c.py:6)"]),
    ("raise in reset", "class C:\n    def reset(self, seed):\n        raise KeyError(seed)\n"
     "    def act(self, obs):\n        return 0.0\n", 1, 0, ["reset() raised KeyError"]),
    ("raise in observe", "class C:\n    def act(self, obs):\n        return -1.0\n"
     "    def observe(self, u, obs):\n        raise RuntimeError('no')\n", 1, 1,
     ["observe() raised RuntimeError: no"]),
    ("returns a string", "class C:\n    def act(self, obs):\n        return '1.5'\n", 1, 0,
     ["act() returned '1.5' (str); expected a finite real number"]),
    ("returns complex", "class C:\n    def act(self, obs):\n        return 1.5 + 2j\n", 1, 0,
     ["returned (1.5+2j) (complex)"]),
    ("returns numpy complex", "import numpy as np\nclass C:\n    def act(self, obs):\n"
     "        return np.array([1.5 + 0j])\n", 1, 0, ["(complex128)"]),
    ("returns NaN", "class C:\n    def act(self, obs):\n        return float('nan')\n", 1, 0,
     ["act() returned nan"]),
    ("returns inf", "class C:\n    def act(self, obs):\n        return 1e999\n", 1, 0,
     ["act() returned inf"]),
    ("returns (2, 2)", "import numpy as np\nclass C:\n    def act(self, obs):\n"
     "        return np.zeros((2, 2))\n", 1, 0, ["of shape (2, 2)"]),
    ("returns (3,)", "class C:\n    def act(self, obs):\n        return [1.0, 2.0, 3.0]\n", 1, 0,
     ["of shape (3,)"]),
    ("returns []", "class C:\n    def act(self, obs):\n        return []\n", 1, 0,
     ["returned [] of shape (0,)"]),
    ("returns None", "class C:\n    def act(self, obs):\n        pass\n", 1, 0,
     ["returned None (NoneType)"]),
    ("returns a bool", "class C:\n    def act(self, obs):\n        return True\n", 1, 0,
     ["returned True (bool)"]),
]


def user_module(tmp_path, source: str, name: str = "c.py") -> Path:
    path = tmp_path / name
    path.write_text(source)
    return path


def user_run(capsys, argv) -> tuple[int, str, list[str]]:
    """Run the CLI; no traceback anywhere; the stderr lines (the error the last one)."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return code, out, [ln.strip() for ln in err.replace("\r", "\n").splitlines() if ln.strip()]


@pytest.mark.parametrize("case, source, status, kept, phrases", USER_CASES,
                         ids=[c[0] for c in USER_CASES])
def test_user_controller_failures(tmp_path, capsys, case, source, status, kept, phrases):
    path = user_module(tmp_path, source)
    out = tmp_path / "o"
    code, stdout, err = user_run(capsys, ["run", "follow", *USER, "--controller", f"{path}:C",
                                          "--out", str(out), "--json"])
    assert code == status, err
    line = err[-1]
    assert line.startswith("rhsim run: error: ") and "--controller" in line, line
    for phrase in phrases:
        assert phrase in line, (phrase, line)
    if kept is None:  # refused before the episode: no run, nothing on stdout
        assert stdout == "" and not (out / "summary.json").exists()
        return
    summary = json.loads(stdout)  # --json: still exactly one object
    written = json.loads((out / "summary.json").read_text())
    assert summary["out"] == str(out) and summary["failure"] == written["failure"]
    assert summary["status"] == "failed" and summary["satisfied"] is False
    assert summary["failure"].startswith(f"step {kept}: ") and phrases[0] in summary["failure"]
    assert summary["steps"] == kept
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert len(rows) == kept + 1  # the steps executed and the state they reached
    assert [float(r["u"]) for r in rows[:-1]] == [-1.0] * kept


def test_user_code_printing_does_not_corrupt_json(tmp_path, capsys):
    path = user_module(tmp_path, "print('import says hi')\nclass C:\n"
                       "    def __init__(self):\n        print('init says hi')\n"
                       "    def reset(self, seed):\n        print('reset says hi')\n"
                       "    def act(self, obs):\n        print('act says hi')\n"
                       "        return -1.0\n")
    code, stdout, err = user_run(capsys, ["run", "follow", *USER, "--controller", f"{path}:C",
                                          "--out", str(tmp_path / "o"), "--json"])
    assert code == 0
    assert json.loads(stdout)["verdicts"]["user"] == 4  # one object, nothing else
    for word in ("import", "init", "reset", "act"):
        assert f"{word} says hi" in err


@pytest.mark.parametrize("ok", ["np.float64(-1.0)", "np.array([-1.0])", "np.array(-1.0)", "-1",
                                "np.int64(-1)", "[-1.0]"])
def test_user_controller_numbers_that_are_accepted(tmp_path, capsys, ok):
    path = user_module(tmp_path, f"import numpy as np\nclass C:\n    def act(self, obs):\n"
                       f"        return {ok}\n")
    out = tmp_path / "o"
    code, _, err = user_run(capsys, ["run", "follow", *USER, "--controller", f"{path}:C",
                                     "--out", str(out)])
    assert code == 0, err
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert [float(r["u"]) for r in rows[:-1]] == [-1.0] * 4


@pytest.mark.parametrize("where, source, status", [
    ("act", "import time\nclass C:\n    def act(self, obs):\n        time.sleep(30)\n", 1),
    ("act, a busy loop", "class C:\n    def act(self, obs):\n        while True:\n"
     "            pass\n", 1),
    ("import", "import time\ntime.sleep(30)\nclass C:\n    def act(self, obs):\n"
     "        return 0.0\n", 2),
    ("__init__", "class C:\n    def __init__(self):\n        while True:\n            pass\n"
     "    def act(self, obs):\n        return 0.0\n", 2),
])
def test_user_code_time_guard(tmp_path, capsys, where, source, status):
    path = user_module(tmp_path, source)
    code, _, err = user_run(capsys, ["run", "follow", *USER, "--controller", f"{path}:C",
                                     "--user-timeout", "0.3", "--out", str(tmp_path / "o")])
    assert code == status
    assert "took longer than 0.3 s" in err[-1] and "--user-timeout" in err[-1]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e9"])
def test_bad_user_timeout(tmp_path, capsys, value):
    line = cli_error(capsys, ["run", "follow", *USER, "--controller", "idm", "--user-timeout",
                              value, "--out", str(tmp_path / "o")])
    assert "--user-timeout" in line


def test_debug_prints_the_user_traceback(tmp_path, capsys):
    path = user_module(tmp_path, "class C:\n    def act(self, obs):\n        return 1 / 0\n")
    assert main(["run", "follow", *USER, "--controller", f"{path}:C", "--debug",
                 "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err and f'"{path}", line 3' in err


@pytest.mark.parametrize("source, status, phrase", [
    ("import sys\nsys.exit(0)\n", 2, "called sys.exit(0)"),
    ("import sys\nclass A:\n    def reset(self, seed):\n        sys.exit(0)\n"
     "    def __call__(self, k, obs, plan):\n        return 0.0\n", 2, "reset() called sys.exit"),
    ("import sys\nclass A:\n    def reset(self, seed):\n        pass\n"
     "    def __call__(self, k, obs, plan):\n        if k == 2:\n            sys.exit(0)\n"
     "        return 0.0\n", 1, "__call__() called sys.exit(0)"),
    ("class A:\n    def reset(self, seed):\n        pass\n"
     "    def __call__(self, k, obs, plan):\n        return '1'\n", 1, "returned '1' (str)"),
])
def test_user_adversary_failures(tmp_path, capsys, source, status, phrase):
    path = user_module(tmp_path, source, "a.py")
    out = tmp_path / "o"
    code, _, err = user_run(capsys, ["run", "follow", *USER, "--controller", "idm",
                                     "--set", "plant=highway", "--adversary", f"{path}:A",
                                     "--out", str(out)])
    assert code == status
    assert "--adversary" in err[-1] and phrase in err[-1], err[-1]
    if status == 1:
        assert json.loads((out / "summary.json").read_text())["status"] == "failed"


def test_sweep_records_user_code_failures(tmp_path, capsys):
    """An episode whose user code exits or raises is a failed row with the reason, the report
    lists it, the other episodes run and the sweep exits 1 (never 0 with rows missing)."""
    path = user_module(tmp_path, "import sys\nclass C:\n    def reset(self, seed):\n"
                       "        self.seed = seed\n    def act(self, obs):\n"
                       "        if self.seed == 1:\n            sys.exit(0)\n"
                       "        if self.seed == 2:\n            raise OSError('disk')\n"
                       "        return -1.0\n")
    out = tmp_path / "sw"
    code = main(["sweep", "follow", "--seeds", "0:3", "--set", "steps=4", "--set", "horizon=3",
                 "--set", "plant=model", "--set", "adversary=hard-brake",
                 "--controller", f"{path}:C", "--workers", "1", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "2 of 3 episodes failed" in err and "Traceback" not in err
    rows = {r["seed"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert rows["0"]["status"] == "ok" and rows["0"]["steps"] == "4"
    assert rows["1"]["status"] == "failed" and "act() called sys.exit(0)" in rows["1"]["error"]
    assert rows["2"]["status"] == "failed" and "raised OSError: disk" in rows["2"]["error"]
    report = (out / "report.md").read_text()
    assert "## Failed episodes" in report and "sys.exit(0)" in report and "OSError" in report


def test_time_guard_restores_the_callers_alarm():
    """call_user arms its own SIGALRM and gives back the caller's (pytest-timeout's, say)
    handler and remaining time."""
    import signal

    from scenarios.controllers import UserCodeError, call_user

    fired = []
    old = signal.signal(signal.SIGALRM, lambda *a: fired.append(1))
    signal.setitimer(signal.ITIMER_REAL, 50.0)
    try:
        assert call_user("f", "controller", 1.0, lambda x: x + 1, 1) == 2
        with pytest.raises(UserCodeError, match="took longer than 0.05 s"):
            call_user("f", "controller", 0.05, lambda: [None for _ in iter(int, 1)])
        left, _ = signal.getitimer(signal.ITIMER_REAL)
        assert 40.0 < left <= 50.0 and not fired
        assert signal.getsignal(signal.SIGALRM) is not signal.SIG_DFL
        signal.setitimer(signal.ITIMER_REAL, 0.01)  # the caller's handler is back
        import time
        time.sleep(0.2)
        assert fired
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_time_guard_off_the_main_thread():
    """From another thread (no signals there) the call runs in a thread joined with the
    timeout; exits and exceptions are reported the same way."""
    import threading
    import time

    from scenarios.controllers import UserCodeError, call_user

    errors = []

    def body():
        for fn in (lambda: time.sleep(5), lambda: exit(4), lambda: 1 / 0):
            try:
                call_user("g", "controller", 0.2, fn)
            except UserCodeError as exc:
                errors.append(str(exc))
        errors.append(call_user("g", "controller", 1.0, lambda: "fine"))

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    assert "took longer than 0.2 s" in errors[0]
    assert "called sys.exit(4)" in errors[1]
    assert "raised ZeroDivisionError" in errors[2]
    assert errors[3] == "fine"


# ============================================================================ gymnasium actions


@pytest.mark.parametrize("action, exc, phrase", [
    (np.zeros((2, 2)), InputError, "shape (2, 2)"),
    (np.zeros(3), InputError, "shape (3,)"),
    ([], InputError, "shape (0,)"),
    ([[1.0, 2.0], [3.0]], InputError, "shape (1,)"),
    ("x", InputTypeError, "real number"),
    (np.array([1 + 1j]), InputTypeError, "complex128"),
    (np.array([np.nan]), InputError, "finite"),
])
def test_gym_refuses_actions_outside_its_space(action, exc, phrase):
    import gymnasium as gym

    env = gym.make("rhsim/Follow-v0", steps=3, plant="model").unwrapped
    env.reset(seed=0)
    with pytest.raises(exc) as info:
        env.step(action)
    assert phrase in str(info.value)
    assert env._k == 0  # nothing moved
    env.close()


def test_gym_step_after_the_end_is_refused():
    import gymnasium as gym

    env = gym.make("rhsim/Follow-v0", steps=2, plant="model").unwrapped
    env.reset(seed=0)
    assert env.step(np.array([0.0], np.float32))[3] is False
    assert env.step(np.float32(0.0))[3] is True  # a scalar is the same action
    with pytest.raises(RuntimeError, match="truncated after 2 steps"):
        env.step([0.0])
    env.reset(seed=0)  # a new episode runs again
    assert env.step([0.0])[3] is False
    # a collision terminates, and then steps are refused too
    env = gym.make("rhsim/Follow-v0", steps=20, plant="model", gap0=1, ego_speed0=30,
                   lead_speed0=0, vl_min=0).unwrapped
    env.reset(seed=0)
    done = False
    for _ in range(20):
        _, _, terminated, truncated, info = env.step([env.scenario.a_max])
        if terminated:
            done = True
            break
    assert done and info["collided"]
    with pytest.raises(RuntimeError, match="terminated by a collision"):
        env.step([0.0])


# ======================================================================= numbers, files (issue 19)


@pytest.mark.parametrize("call, exc, phrase", [
    (lambda: car_problem(eps="1e999999999"), ProblemError, "exponent is out of range"),
    (lambda: car_problem(x0=["1e999999999", 20, 20]), ProblemError, "[system.x0]"),
    (lambda: car_problem(x0=["1e-999999999", 20, 20]), ProblemError, "exponent"),
    (lambda: car_problem(eps="1" * 2000), ProblemError, "at most 1000 characters"),
    (lambda: car_problem(formula="G[1,3](gap >= " + "9" * 5000 + ")"), ProblemError,
     "5000 characters"),
    (lambda: synth.verify(car_problem(), [["1e999999999"]] * 10), ProblemError,
     "controls[0][0]"),
    (lambda: synth.solve(car_problem(), seed=-1), InputError, "seed must be an integer in 0.."),
    (lambda: car_problem(formula=123), TypeError, "formula must be an STL Formula"),
    (lambda: LinearSystem(A="abc", B=[[1]], C=[[1]]), TypeError, "A must be a matrix"),
    (lambda: LinearSystem(A=None, B=[[1]], C=[[1]]), TypeError, "A must be a square matrix"),
])
def test_numbers_that_would_hang_and_wrong_types(call, exc, phrase):
    with pytest.raises(exc) as info:
        call()
    assert isinstance(info.value, SynthError) and isinstance(info.value, ValueError)
    assert phrase in str(info.value)


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path, capsys):
    import os

    fifo = tmp_path / "p.toml"
    os.mkfifo(fifo)
    assert "is a FIFO" in cli_error(capsys, ["solve", str(fifo)])
    assert "is a FIFO" in cli_error(capsys, ["run", str(fifo)])


@pytest.mark.parametrize("argv", [
    ["solve", str(CAR), "--boxes-png", "{tmp}/missing/b.png"],
    ["games", "--horizon", "2", "--png", "{tmp}/missing/D.png"],
])
def test_a_figure_into_a_missing_folder_is_refused_first(tmp_path, capsys, argv):
    line = cli_error(capsys, [a.format(tmp=tmp_path) for a in argv])
    assert "does not exist" in line and "missing" in line


# ======================================================================= formula length (issue 19)


def _long_formula(chars: int) -> str:
    parts, n, i = [], 0, 0
    while n < chars:
        p = f"G[1,10](gap + {i}*v >= {i % 7})"
        parts.append(p)
        n, i = n + len(p) + 3, i + 1
    return " & ".join(parts)


def test_a_400_kb_formula_is_refused_at_once(tmp_path, capsys):
    # the 400 kB formula was parsed outside any budget (12 s); now its length is
    # refused before it is read, naming the file and key, in well under a second
    import time

    text = _long_formula(400_000)
    path = variant(tmp_path, "big", "", formula=f'"{text}"')
    t0 = time.perf_counter()
    line = cli_error(capsys, ["solve", path, "--timeout", "5"])
    assert time.perf_counter() - t0 < 2.0
    assert path in line and "[spec.formula]" in line
    assert f"{len(text)} characters" in line and "limit of 10000" in line
    assert len(line) < 400  # the text is not echoed


def test_formula_length_limit_and_worst_case_parse_time():
    import time

    from synth.validate import MAX_FORMULA_CHARS

    ok = _long_formula(MAX_FORMULA_CHARS - 40)
    assert len(ok) <= MAX_FORMULA_CHARS
    t0 = time.perf_counter()
    phi = synth.parse(ok)
    assert time.perf_counter() - t0 < 3.0  # ~0.3 s unloaded; the bound a step can wait
    assert len(phi.args) == ok.count("G[")
    with pytest.raises(synth.SpecSyntaxError, match="more than the limit of 10000"):
        synth.parse(ok + " & " + ok)
    from synth.objective import parse_objective

    with pytest.raises(ProblemError, match="objective has 10801 characters"):
        parse_objective("abs(v) + " * 1200 + "v")


def test_too_many_predicate_instances_are_refused_before_any_encoding():
    # 480 predicates read at each of 21 steps: 10080 instances, ~10 s of encodings that no
    # timeout could stop; refused when the problem is built, naming the key
    import time

    def formula(n):
        return "G[0,20](" + " & ".join(f"gap >= {-i}" for i in range(n)) + ")"

    t0 = time.perf_counter()
    with pytest.raises(ProblemError, match=r"\[spec.formula\].*10080 predicate instances"):
        car_problem(formula=formula(480), horizon=20)
    assert time.perf_counter() - t0 < 5.0
    car_problem(formula=formula(470), horizon=20)  # 9870 instances: accepted
