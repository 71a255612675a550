"""Bring your own (issue 12): scenario files with their own spec, user controllers and
adversaries, the gymnasium environments, run folders, pictures and the testing helper.

Closed-loop runs are a few steps (``--steps 5 --horizon 5``) so the file stays short.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scripts.cli import main
from synth.errors import ProblemError

FAST = ["--steps", "5", "--horizon", "5"]

MY_SCENARIO = """\
[scenario]
base = "follow"
adversary = "hard-brake"
gap0 = 20

[spec]
guarantee = "gap >= 8 & v >= 0 & v <= 38"
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ============================================================================ scenario files


def test_scenario_file_with_its_own_guarantee_runs_and_audits(tmp_path, capsys):
    f = write(tmp_path / "mine.toml", MY_SCENARIO)
    out = tmp_path / "run"
    assert main(["run", str(f), *FAST, "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["scenario"] == "mine"
    assert s["phi"] == "vl >= -1 -> (gap >= 8 & v >= 0 & v <= 38)"
    assert s["config"]["guarantee"] == "gap >= 8 & v >= 0 & v <= 38"
    assert s["config"]["gap0"] == 20.0
    # the robustness is the file's guarantee over the recorded states (the default spec's,
    # gap - 5 and v <= 40, would be larger): recomputed here from trajectory.csv
    import csv

    with (out / "trajectory.csv").open() as fh:
        rows = [{k: float(r[k]) for k in ("gap", "v")} for r in csv.DictReader(fh)]
    mine = min(min(r["gap"] - 8, r["v"], 38 - r["v"]) for r in rows)
    default = min(min(r["gap"] - 5, r["v"], 40 - r["v"]) for r in rows)
    assert s["robustness"] == pytest.approx(mine, abs=1e-9) and mine < default
    assert main(["audit", str(out)]) == 0  # rebuilt from the config's spec text
    assert "PASSED" in capsys.readouterr().out


def test_scenario_file_assumption_and_the_controller_spec():
    from scenarios.library import load_scenario_file, resolve_scenario

    sc = resolve_scenario("follow")
    assert sc.spec().guarantee == resolve_scenario("follow").spec().guarantee
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        f = write(Path(d) / "a.toml", '[spec]\nassume = "vl >= 1"\nguarantee = "gap >= 6"\n')
        sc = load_scenario_file(f)
    assert sc.name == "a" and sc.phi_text == "vl >= 1 -> (gap >= 6)"
    spec = sc.spec()
    assert str(spec.assume).replace(" ", "") in ("vl>=1", "(vl>=1)")
    assert spec.terminal is not None and spec.tail == (sc.a_min,)  # the scenario's terminal


@pytest.mark.parametrize("text, where, what", [
    ('[spec]\nguarantee = "gap >= 8 & speed >= 0"\n', "[spec.guarantee]", "unknown signal"),
    ('[spec]\nguarantee = "gap >= "\n', "[spec.guarantee]", "does not parse"),
    ('[spec]\nguarantee = "G[0,50](gap >= 1)"\n', "[spec.guarantee]", "horizon"),
    ('[spec]\nfoo = "gap >= 1"\n', "[spec.foo]", "unknown key"),
    ('[spec]\nassume = 3\n', "[spec.assume]", "STL text"),
    ('[scenario]\ngap0 = "x"\n', "[scenario.gap0]", "expected a float"),
    ('[scenario]\ngap0 = -3\n', "[scenario.gap0]", "gap0 must be in"),
    ('[scenario]\nbase = "nope"\n', "[scenario.base]", "bundled scenarios: follow"),
    ('[scenario]\nnope = 1\n', "[scenario.nope]", "unknown setting"),
    ('[scenario]\nguarantee = "gap >= 1"\n', "[scenario.guarantee]", "goes in [spec]"),
    ('[other]\n', "[other]", "unknown table"),
    ('[scenario\n', "", "not valid TOML"),
])
def test_bad_scenario_files_name_the_file_and_key(tmp_path, capsys, text, where, what):
    f = write(tmp_path / "bad.toml", text)
    assert main(["run", str(f), *FAST, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert str(f) in err and where in err and what in err
    from scenarios.library import load_scenario_file

    with pytest.raises(ProblemError):
        load_scenario_file(f)


def test_bundled_scenarios_are_package_files():
    from scenarios.library import BUNDLED_DIR, SCENARIOS, load_scenario_file

    assert list(SCENARIOS) == ["follow", "stop-and-go", "cut-in", "platoon"]
    for name, sc in SCENARIOS.items():
        assert load_scenario_file(BUNDLED_DIR / f"{name}.toml") == sc
        assert not sc.custom_spec  # the default spec follows d_safe, v_max
    assert SCENARIOS["cut-in"].cut_in_time == 3.0


def test_sweep_takes_a_scenario_file(tmp_path):
    f = write(tmp_path / "mine.toml", MY_SCENARIO)
    out = tmp_path / "sw"
    assert main(["sweep", str(f), "--seeds", "0:1", "--workers", "1", "--quiet",
                 "--set", "steps=3", "--set", "horizon=3", "--out", str(out)]) == 0
    import csv

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 1 and rows[0]["status"] == "ok" and rows[0]["scenario"] == "mine"


# ============================================================================ user code

MY_CODE = """\
class Cautious:
    '''Brakes gently below 40 m of gap, else holds its speed.'''

    def __init__(self, scenario):
        self.a_min = scenario.a_min
        self.seeds = []

    def reset(self, seed):
        self.seeds.append(seed)

    def act(self, observation):
        gap, v, vl = observation
        return -1.0 if gap < 40 else 0.0


def make_lead():
    class Lead:
        def reset(self, seed):
            self.seed = seed

        def __call__(self, k, obs, plan):
            assert plan is None  # a user controller has no plan
            return -100.0  # clipped to al_min (and to what keeps the lead from reversing)
    return Lead()
"""


def test_controller_and_adversary_from_the_users_file(tmp_path, capsys):
    code = write(tmp_path / "my_ctrl.py", MY_CODE)
    out = tmp_path / "run"
    assert main(["run", "follow", *FAST, "--controller", f"{code}:Cautious",
                 "--adversary", f"{code}:make_lead", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["controller"] == f"{code}:Cautious" and s["controller_kind"] == "user"
    assert s["adversary"] == f"{code}:make_lead" and s["adversary_kind"] == "user"
    assert s["verdicts"]["user"] == 5 and s["certified"] is False
    import csv

    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert [float(r["u"]) for r in rows[:-1]] == [-1.0] * 5
    assert [float(r["w"]) for r in rows[:-1]] == [-6.0] * 5  # clipped to al_min
    assert not (out / "certificates.jsonl").exists()
    assert main(["audit", str(out)]) == 0  # uncertified, not a failure
    assert "user: 5 uncertified" in capsys.readouterr().out


def test_controller_from_a_module(tmp_path, monkeypatch):
    write(tmp_path / "my_pkg_ctrl.py", MY_CODE)
    monkeypatch.syspath_prepend(str(tmp_path))
    from scenarios.controllers import Controller, make_user_controller
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    sc = get_scenario("follow").with_settings({"steps": "3", "plant": "model"})
    ctrl = make_user_controller("my_pkg_ctrl:Cautious", sc)
    assert isinstance(ctrl.inner, Controller)
    r = run_episode(sc, 4, controller="my_pkg_ctrl:Cautious", adversary="hard-brake")
    assert r.verdicts == ["user"] * 3 and r.summary()["controller"] == "my_pkg_ctrl:Cautious"


@pytest.mark.parametrize("ref, what", [
    ("{code}:Nope", "has no attribute 'Nope'"),
    ("{tmp}/missing.py:X", "is not a file"),
    ("os:getcwd", "no act(observation) method"),
    ("no_such_module_xyz:X", "cannot import"),
    ("{code}:", "expected module:attr"),
])
def test_bad_controller_references_exit_2(tmp_path, capsys, ref, what):
    code = write(tmp_path / "my_ctrl.py", MY_CODE)
    ref = ref.format(code=code, tmp=tmp_path)
    assert main(["run", "follow", *FAST, "--controller", ref,
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert what in err and len(err.strip().splitlines()) == 1


# ============================================================================ gymnasium


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # the units are m/s^2
@pytest.mark.parametrize("env_id", ["rhsim/Follow-v0", "rhsim/StopAndGo-v0", "rhsim/CutIn-v0",
                                    "rhsim/Platoon-v0"])
def test_every_bundled_id_passes_check_env(env_id):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import scenarios

    assert env_id in scenarios.ENV_IDS.values()
    env = gym.make(env_id, steps=5)
    try:
        check_env(env.unwrapped)
        obs, info = env.reset(seed=1)
        assert env.observation_space.contains(obs)
        assert np_bounded(env.observation_space) and info["robustness"] == float("inf")
        n, done = 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            n += 1
            done = terminated or truncated
            assert -11.0 <= reward <= 1.0 and env.observation_space.contains(obs)
        assert truncated and not terminated and n == 5  # truncation at the scenario's steps
        assert set(info) >= {"gap", "robustness", "phi_held"}
        assert info["phi_held"] == (info["robustness"] >= 0)
    finally:
        env.close()


def np_bounded(space) -> bool:
    return bool(space.is_bounded("both"))


def test_env_adversary_is_inside_and_reward_is_documented():
    import gymnasium as gym

    env = gym.make("rhsim/Follow-v0", steps=4, adversary="hard-brake", adversary_start=0,
                   plant="model")
    env.reset(seed=0)
    _, r, *_, info = env.step([0.0])
    assert info["k"] == 1 and info["robustness"] > 0
    assert r == pytest.approx(25.0 / 30.0)  # progress min(v, v_target) / v_target
    env.close()


# ============================================================================ runs


def test_a_fresh_folder_per_run_and_no_silent_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["run", "follow", *FAST, "--controller", "idm", "--quiet"]
    assert main(argv) == 0 and main(argv) == 0
    outs = capsys.readouterr().out.split()
    assert outs == [str(Path("runs") / "follow-0"), str(Path("runs") / "follow-0-1")]
    assert all((tmp_path / o / "summary.json").is_file() for o in outs)
    # an existing non-empty --out is refused (exit 2, one line), replaced with --force
    before = (tmp_path / outs[0] / "summary.json").read_text()
    assert main([*argv, "--out", outs[0]]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err
    assert (tmp_path / outs[0] / "summary.json").read_text() == before
    assert main([*argv, "--out", outs[0], "--force", "--seed", "3"]) == 0
    assert json.loads((tmp_path / outs[0] / "summary.json").read_text())["seed"] == 3


def test_list_shows_scenarios_adversaries_controllers_and_settings(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for word in ("follow", "stop-and-go", "cut-in", "worst-case", "hard-brake", "rhc", "idm",
                 "FILE.py:ATTR", "rhsim/CutIn-v0"):
        assert word in out
    (gap0,) = [ln for ln in out.splitlines() if ln.split()[:1] == ["gap0"]]
    assert "30.0" in gap0 and "[m]" in gap0 and "gap" in gap0
    (amin,) = [ln for ln in out.splitlines() if ln.split()[:1] == ["a_min"]]
    assert "-6.0" in amin and "[m/s^2]" in amin


def test_every_option_has_help_text():
    import argparse

    from scripts.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if not isinstance(a, argparse._HelpAction) and not a.help:
                missing.append(f"{name} {a.dest}")
    assert not missing, missing
    assert {"run", "sweep", "list", "audit", "plot", "solve"} <= set(sub.choices)


def test_sweep_records_every_setting_keeps_trajectories_and_compares_controllers(tmp_path,
                                                                                  capsys):
    import csv

    from scenarios.settings import FLAT

    out = tmp_path / "sw"
    assert main(["sweep", "follow", "--seeds", "0:1", "--workers", "1", "--quiet",
                 "--controller", "rhc,idm", "--adversary", "hard-brake",
                 "--set", "steps=3", "--set", "horizon=3", "--set", "gap0=22",
                 "--keep-trajectories", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert sorted(r["controller"] for r in rows) == ["idm", "rhc"]
    settings = set(FLAT)  # every flat setting is a column
    assert settings <= set(rows[0]) and "config_hash" not in rows[0]
    assert {r["gap0"] for r in rows} == {"22.0"} and {r["horizon"] for r in rows} == {"3"}
    report = (out / "report.md").read_text()
    assert "| rhc vs hard-brake |" in report and "| idm vs hard-brake |" in report
    assert "Worst episode" in report and "rhsim plot" in report
    for r in rows:  # every episode's trajectory is kept and redrawn by rhsim plot
        d = Path(r["trajectory"])
        assert (d / "trajectory.csv").is_file() and (d / "summary.json").is_file()
    assert main(["plot", rows[0]["trajectory"]]) == 0
    assert (Path(rows[0]["trajectory"]) / "trajectory.png").is_file()
    capsys.readouterr()


# ============================================================================ pictures


def test_animation_is_mp4_when_imageio_ffmpeg_is_installed_else_gif(tmp_path, monkeypatch):
    import numpy as np

    from scripts.plots import animation as plots

    frames = [np.full((320, 1280, 3), 90, np.uint8) for _ in range(3)]
    caps = [[f"t = {k * 0.2:.1f} s", "gap 30.00 m", "verdict dominant"] for k in range(3)]
    marked = plots.overlay(frames[0], caps[0])
    assert marked.shape == frames[0].shape and (marked != frames[0]).any()
    path = plots.write_animation(frames, tmp_path / "a", fps=5, captions=caps)
    assert path.suffix == (".mp4" if plots.have_mp4() else ".gif") and path.stat().st_size
    monkeypatch.setattr(plots, "have_mp4", lambda: False)
    gif = plots.write_animation(frames, tmp_path / "b", fps=5, captions=caps)
    assert gif.suffix == ".gif" and gif.read_bytes()[:3] == b"GIF"


def test_cut_in_run_marks_the_cut_in_and_the_plot_has_robustness(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "cut"
    assert main(["run", "cut-in", "--controller", "idm", "--steps", "20", "--set",
                 "cut_in_time=0", "--set", "cut_in_window=0", "--out", str(out),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["cut_in_step"] is not None and 0 < s["cut_in_time"] <= 4.0
    w, h = Image.open(out / "trajectory.png").size
    assert (w, h) == (1600, 1450)  # gap, speeds, accelerations, headway/TTC, robustness


def test_run_renders_the_road_at_a_useful_size_with_an_overlay(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    import imageio.v2 as imageio

    from scripts.plots import animation as plots

    out = tmp_path / "vid"
    assert main(["run", "follow", "--controller", "idm", "--steps", "3", "--gif",
                 "--out", str(out), "--quiet"]) == 0
    name = "episode.mp4" if plots.have_mp4() else "episode.gif"
    reader = imageio.get_reader(out / name)
    n = reader.count_frames() if name.endswith(".mp4") else reader.get_length()
    first = reader.get_data(0)
    reader.close()
    assert n == 4 and first.shape[0] < 320 // 2 + 80  # a frame per state, cropped to the road
    assert first.shape[0] % 16 == 0 and first.shape[1] % 16 == 0
    assert first[10:60, 10:250].mean() < first[-30:, :].mean()  # the caption band, the road


# ============================================================================ testing helper

from scenarios.testing import assert_safe, parametrize  # noqa: E402
from scenarios.testing import run as run_scenario  # noqa: E402


@pytest.fixture(scope="module")
def my_scenario(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("sc") / "mine.toml", MY_SCENARIO)


@parametrize(seeds=range(2), adversaries=["hard-brake", "random"])
def test_the_helper_tests_a_users_scenario(my_scenario, seed, adversary):
    result = run_scenario(my_scenario, seed, adversary=adversary, steps=5, horizon=5,
                          plant="model")
    assert result.scenario.guarantee == "gap >= 8 & v >= 0 & v <= 38"
    assert_safe(result, certified=True)


def test_assert_safe_says_what_failed(tmp_path):
    code = write(tmp_path / "gas.py", "class Gas:\n    def act(self, obs):\n        return 3.0\n")
    result = run_scenario("follow", 0, controller=f"{code}:Gas", adversary="hard-brake",
                          steps=8, gap0=6, plant="model")
    with pytest.raises(AssertionError, match=r"follow \(seed 0, .*gas.py:Gas.*not safe: "
                       r"robustness -?[\d.]+ < 0: G\(.*\) first fails by step \d"):
        assert_safe(result)
    with pytest.raises(AssertionError, match="uncertified step"):
        assert_safe(run_scenario("follow", 0, controller="idm", steps=2), certified=True)
    assert parametrize(seeds=[1], adversaries=["x.py:A"]).args[1] == [(1, "x.py:A")]


# ============================================================================ docs


def _blocks(path: str, lang: str) -> list[str]:
    import re

    text = (Path(__file__).resolve().parents[2] / path).read_text()
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


# The guide's gymnasium examples (section 4) run in tests/scenarios/test_gym_guide.py.


def test_the_guides_controller_and_adversary_plug_in(tmp_path, capsys):
    py = _blocks("docs/guide.md", "python")
    ctrl = write(tmp_path / "my_ctrl.py", next(b for b in py if "class Cautious" in b))
    adv = write(tmp_path / "my_adv.py", next(b for b in py if "class Swerve" in b))
    toml = write(tmp_path / "my_scenario.toml",
                 next(b for b in _blocks("docs/guide.md", "toml") if "[scenario]" in b))
    assert main(["run", str(toml), "--steps", "5", "--controller", f"{ctrl}:Cautious",
                 "--adversary", f"{adv}:Swerve", "--out", str(tmp_path / "o"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["verdicts"]["user"] == 5 and s["phi"].endswith("(gap >= 8 & v >= 0 & v <= 38)")
