"""Hostile input (issue 13): every case ends in a typed error naming the key, file or flag --
exit status 2 and one line on stderr for the CLI -- never a traceback, a hang or silence.

The CLI runs in-process (``scripts.cli.main``); nothing here runs more than a couple of steps
of an episode.
"""

from __future__ import annotations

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

