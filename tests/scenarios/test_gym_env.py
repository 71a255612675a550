"""The gymnasium environments' highway-env and gymnasium habits (issue 20): the ``config`` dict,
``configure()``, ``reset(options=...)``, every id registered by ``import scenarios``, the
normalised action space, ``gym.make_vec`` and ``RecordVideo``.

Oracles: the simulator's own state (the observation at ``reset`` is the start state the
settings ask for; the speed change of one step is the applied acceleration times T, exactly, in
the linear model), :meth:`scenarios.library.Scenario.replace` for the errors every scenario
setting gives, gymnasium's ``check_env`` and a single environment for the vector one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import scenarios
from scenarios.gym_env import ENV_IDS, WORLD_ENV_ID, denormalize
from scenarios.library import get_scenario
from synth.errors import ProblemError, ProblemTypeError

ROOT = Path(__file__).resolve().parents[2]
FAST = {"plant": "model", "adversary": "random", "steps": 4}


def make(**settings):
    return gym.make("rhsim/Follow-v0", **{**FAST, **settings})


# ============================================================================ registration


def test_import_scenarios_registers_every_id_and_imports_neither_highway_env_nor_z3():
    code = ("import sys, gymnasium as gym, scenarios\n"
            "ids = sorted(k for k in gym.registry if k.startswith('rhsim/'))\n"
            "print(' '.join(ids))\n"
            "print('highway_env' in sys.modules, 'z3' in sys.modules)\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, env=env).stdout.split("\n")
    assert set(out[0].split()) >= {*ENV_IDS.values(), WORLD_ENV_ID, "rhsim/FollowWorld-v0"}
    assert out[1] == "False False"  # registration by entry-point string: nothing heavy yet
    assert set(scenarios.ENV_IDS.values()) <= set(gym.registry)


def test_the_raw_world_takes_highway_envs_config():
    import scenarios.highway as hw

    assert hw.ENV_ID == WORLD_ENV_ID
    env = gym.make(WORLD_ENV_ID, config={"gap0": 17.0, "ego_speed0": 20.0})
    try:
        obs, _ = env.reset(seed=0)
        assert obs.tolist() == [17.0, 20.0, 25.0]
        env.unwrapped.set_lead_acceleration(-3.0)
        obs, *_ = env.step(np.array([0.0]))  # ContinuousAction: 0 -> the middle of (-6, 3)
        assert obs[2] == pytest.approx(25.0 - 3.0 * 0.2)
        assert obs[1] == pytest.approx(20.0 - 1.5 * 0.2)
    finally:
        env.close()


# =================================================================== config, configure, options


def test_config_dict_keywords_and_dotted_names_set_the_start_state():
    env = gym.make("rhsim/Follow-v0", config={"gap0": 15, "world.ego_speed0": 21.5,
                                              **FAST}, lead_speed0=np.float32(22))
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [15.0, 21.5, 22.0]  # the simulator starts where the config says
    sc = env.unwrapped.scenario
    assert isinstance(sc.gap0, float) and sc.steps == 4 and sc.adversary == "random"
    assert env.unwrapped.config["gap0"] == 15.0 and env.unwrapped.config["steps"] == 4
    # every setting is in config, as a scenario file or summary.json names it
    assert set(env.unwrapped.config) == {*get_scenario("follow").to_dict(), "normalize_action"}
    env.close()


def test_configure_takes_effect_at_the_next_reset_and_options_for_one_episode():
    env = make(gap0=20)
    u = env.unwrapped
    assert env.reset(seed=0)[0][0] == 20.0
    u.configure({"gap0": 40, "steps": 6})
    assert u.scenario.gap0 == 20.0  # the running episode is left alone (highway-env: at reset)
    env.step([0.0])
    assert env.reset(seed=0)[0][0] == 40.0 and u.scenario.steps == 6
    # options: this episode only
    assert env.reset(seed=0, options={"gap0": 12, "world.lead_speed0": 20})[0].tolist() \
        == [12.0, 25.0, 20.0]
    assert env.reset(seed=0)[0].tolist() == [40.0, 25.0, 25.0]
    # highway-env's form, options={"config": ...}: kept
    assert env.reset(seed=0, options={"config": {"gap0": 33}})[0][0] == 33.0
    assert env.reset(seed=0)[0][0] == 33.0 and u.config["gap0"] == 33.0
    # an edit of config itself is read at the next reset, as in highway-env
    u.config["gap0"] = 27.0
    assert env.reset(seed=0)[0][0] == 27.0
    # the episode length follows: truncated after the configured steps
    n, done = 0, False
    while not done:
        *_, terminated, truncated, _ = env.step([0.0])
        n, done = n + 1, terminated or truncated
    assert n == 6 and truncated
    env.close()


def test_the_spaces_are_the_episodes():
    env = make()
    env.reset(seed=0, options={"a_min": -4.0, "a_max": 2.0})
    assert env.action_space.low[0] == -4.0 and env.action_space.high[0] == 2.0
    env.reset(seed=0)
    assert env.action_space.low[0] == -6.0 and env.action_space.high[0] == 3.0
    env.close()


BAD = [
    ({"gapp0": 1.0}, ProblemError, "unknown setting 'gapp0'"),
    ({"gap0": "15"}, ProblemTypeError, "gap0 must be a number, got str"),
    ({"gap0": True}, ProblemTypeError, "gap0 must be a number, got bool"),
    ({"gap0": -1.0}, ProblemError, "gap0 must be in (0, 10000]"),
    ({"gap0": float("nan")}, ProblemError, "gap0 must be finite"),
    ({"steps": 2.5}, ProblemTypeError, "steps must be an integer"),
    ({"adversary": "nobody"}, ProblemError, "unknown adversary 'nobody'"),
    ({"al_min": 1.0}, ProblemError, "al_min must be in [-100, 0]"),
    ({"normalize_action": "yes"}, ProblemTypeError, "normalize_action must be true or false"),
]


@pytest.mark.parametrize("bad, exc, phrase", BAD, ids=[str(b[0]) for b in BAD])
@pytest.mark.parametrize("where", ["make", "config", "configure", "options", "options-config",
                                   "config-edit"])
def test_bad_settings_are_refused_everywhere_with_the_scenarios_error(bad, exc, phrase, where):
    (key, value), = bad.items()
    if key in ("gapp0", "normalize_action"):
        oracle = None
    else:  # what every scenario setting says for it (a file, --set, Scenario.replace)
        with pytest.raises(ProblemError) as ref:
            get_scenario("follow").replace(**bad)
        oracle = ref.value
    if where in ("make", "config"):
        with pytest.raises(exc) as got:
            if where == "make":
                make(**bad)
            else:
                gym.make("rhsim/Follow-v0", config={**FAST, **bad})
    else:
        env = make(gap0=20)
        u = env.unwrapped
        env.reset(seed=0)
        before = dict(u.config)
        with pytest.raises(exc) as got:
            if where == "configure":
                u.configure(bad)
            elif where == "options":
                env.reset(seed=0, options=bad)
            elif where == "options-config":
                env.reset(seed=0, options={"config": bad})
            else:
                u.config[key] = value
                env.reset(seed=0)
        if where != "config-edit":
            assert u.config == before  # nothing changed
            assert env.reset(seed=0)[0][0] == 20.0
        env.close()
    assert phrase in str(got.value)
    if oracle is not None:
        assert type(got.value) is type(oracle)
    if where in ("make", "config") and isinstance(got.value, TypeError):
        # gym.make re-raises a TypeError of the env's constructor as type(e)(f"{e} was raised
        # from the environment creator ..."): the same type and message, with its context
        assert "raised from the environment creator for rhsim/Follow-v0" in str(got.value)
        return
    assert got.value.key == key
    if oracle is not None:
        assert str(got.value) == str(oracle)


def test_highway_envs_own_keys_say_what_they_are_here():
    with pytest.raises(ProblemError, match=r"unknown setting 'duration' in config \(highway-env's "
                       r"episode length \[s\]: here steps"):
        make(config={"duration": 40})


def test_rendering_the_model_plant_is_refused_at_make():
    with pytest.raises(ProblemError, match=r"\[plant\]: plant 'model' cannot render"):
        gym.make("rhsim/Follow-v0", plant="model", render_mode="rgb_array")
    env = gym.make("rhsim/Follow-v0", render_mode="rgb_array", steps=3, adversary="random")
    env.reset(seed=0)
    with pytest.raises(ProblemError, match="plant 'model' cannot render"):
        env.reset(seed=0, options={"plant": "model"})
    env.step([0.0])  # the episode that ran goes on
    env.close()


def test_bad_containers_and_a_key_given_twice():
    with pytest.raises(ProblemError, match="gap0 is set twice: in config= and as a keyword"):
        make(config={"gap0": 10.0}, gap0=11.0)
    env = make()
    with pytest.raises(ProblemError, match="gap0 is set twice in options"):
        env.reset(options={"gap0": 10.0, "world.gap0": 11.0})
    with pytest.raises(ProblemTypeError, match="options must be a dict"):
        env.reset(options=[("gap0", 10.0)])
    with pytest.raises(ProblemTypeError, match=r"configure\(\) must be a dict"):
        env.unwrapped.configure("gap0=10")
    env.close()


# ============================================================================ robustness


@pytest.mark.parametrize("spec", [{}, {"guarantee": "G[0,3](a <= 2) & F[0,2](gap >= 3)"},
                                  {"guarantee": "gap >= 5 | F[1,4](v <= 20 & al >= 0)",
                                   "assume": "G[0,2](vl >= 0)"}])
def test_the_step_wise_robustness_is_the_whole_runs(spec):
    """info's robustness (kept incrementally, on the last h + 2 states) against
    robustness_per_step over the whole run so far, at every step."""
    from scenarios.episode import robustness_per_step

    env = make(steps=30, gap0=25.0, **spec)
    u = env.unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(30):
        _, _, terminated, truncated, info = env.step([rng.uniform(-6, 3)])
        full = robustness_per_step(u.phi, np.array(u._states), np.array(u._us),
                                   np.array(u._ws))
        if len(full):
            seen += 1
            assert info["robustness"] == float(np.min(full))
            assert info["step_robustness"] == float(full[-1])
        else:
            assert info["robustness"] == info["step_robustness"] == float("inf")
        if terminated or truncated:
            break
    assert seen >= 5
    env.close()


# ============================================================================ normalised actions


@pytest.mark.parametrize("env_id, plant", [(i, "highway") for i in ENV_IDS.values()]
                         + [("rhsim/Follow-v0", "model")])
def test_normalize_action_passes_check_env_without_the_symmetry_warning(env_id, plant):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, plant=plant, normalize_action=True, steps=4, adversary="random")
    assert (env.action_space.low[0], env.action_space.high[0]) == (-1.0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of check_env fails the test
        # (the model plant has no frames: its render mode is not checked)
        check_env(env.unwrapped, skip_render_check=plant == "model")
    env.close()


def test_without_normalize_action_check_env_warns():
    from gymnasium.utils.env_checker import check_env

    raw = make()  # without the option the checker does warn (the test above can fail)
    with pytest.warns(UserWarning, match="symmetric and normalized"):
        check_env(raw.unwrapped, skip_render_check=True)
    raw.close()


@pytest.mark.parametrize("plant", ["model", "highway"])
def test_normalised_actions_map_affinely_onto_the_bounds(plant):
    a_min, a_max = -5.0, 2.0  # not symmetric: the map is not a scaling
    env = make(plant=plant, a_min=a_min, a_max=a_max, normalize_action=True,
               adversary="hard-brake", adversary_start=100, ego_speed0=25.0)
    T = env.unwrapped.scenario.period
    for x in (-1.0, -0.5, 0.0, 0.3, 1.0, 1.7, -3.0):
        obs, _ = env.reset(seed=0)
        new, *_, info = env.step(np.array([x], np.float32))
        xf = float(np.float32(x))  # the action as the space holds it
        expected = a_min + (min(max(xf, -1.0), 1.0) + 1.0) * (a_max - a_min) / 2.0
        # the simulator's speed change is the applied acceleration times T
        assert (new[1] - obs[1]) / T == pytest.approx(expected, abs=1e-9)
        assert info["ego_accel"] == pytest.approx(expected, abs=1e-12)
        assert denormalize(xf, a_min, a_max) == pytest.approx(expected, abs=1e-12)
    assert denormalize(-1.0, a_min, a_max) == a_min and denormalize(1.0, a_min, a_max) == a_max
    env.close()


# ============================================================================ vectorised, video


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_steps_as_single_environments_do(mode):
    n, seeds = 2, [0, 5]
    venv = gym.make_vec("rhsim/Follow-v0", num_envs=n, vectorization_mode=mode, **FAST)
    try:
        obs, _ = venv.reset(seed=seeds)
        actions = np.array([[1.0], [-2.0]], np.float32)
        got = [obs]
        for _ in range(3):
            obs, reward, terminated, truncated, info = venv.step(actions)
            got.append(obs)
        assert obs.shape == (n, 3) and reward.shape == (n,)
    finally:
        venv.close()
    for i, seed in enumerate(seeds):  # each sub-env is the single env with its seed
        env = make()
        want = [env.reset(seed=seed)[0]]
        for _ in range(3):
            want.append(env.step(actions[i])[0])
        np.testing.assert_array_equal(np.array(got)[:, i], np.array(want))
        env.close()


def test_record_video_writes_the_episode(tmp_path):
    pytest.importorskip("moviepy", minversion="2.0",
                        reason="RecordVideo needs moviepy >= 2: pip install -e '.[video]'")
    from gymnasium.wrappers import RecordVideo

    steps = 3
    env = RecordVideo(gym.make("rhsim/Follow-v0", render_mode="rgb_array", steps=steps,
                               adversary="random"), str(tmp_path / "videos"), disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        *_, terminated, truncated, _ = env.step([0.0])
        done = terminated or truncated
    env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    frames = _read_moviepy(video)
    assert len(frames) == steps + 1  # the reset frame and one per step
    assert frames[0].shape[:2] == (320, 1280)  # scenarios.highway.RENDER_CONFIG


def _read_moviepy(path):
    try:
        from moviepy import VideoFileClip  # moviepy >= 2
    except ImportError:
        from moviepy.editor import VideoFileClip
    clip = VideoFileClip(str(path))
    try:
        return list(clip.iter_frames())
    finally:
        clip.close()
