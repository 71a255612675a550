"""A scenario's typed parts, its spec families, its file tables and the one controller
interface (scenarios.library, scenarios.settings, scenarios.specs, scenarios.controllers).

Oracles: the parser (a family's ASTs must be what its printed text parses to, and the
terminal sets what the text the code used to build parses to), the flat settings (tables,
dotted keys and parts must name the same scenario), and the episode's own trajectory (what a
user controller observes is what the run recorded).
"""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys
from dataclasses import fields
from fractions import Fraction

import numpy as np
import pytest

from scenarios.controllers import (
    EgoController,
    IdmController,
    RhcController,
    UserController,
    make_controller,
)
from scenarios.episode import run_episode
from scenarios.library import BUNDLED, Scenario, get_scenario, load_scenario_file
from scenarios.settings import (
    FLAT,
    PART_ATTRS,
    TABLE_KEYS,
    AdversarySettings,
    ControllerSettings,
    WorldSettings,
    flat_names,
)
from scenarios.specs import BandSpec, GapSpec, number_text
from synth import parse
from synth.errors import ProblemError, ProblemTypeError

VARIANTS = [
    ("follow", {}),
    ("platoon", {}),
    ("follow", {"policy_frequency": "10", "simulation_frequency": "30", "a_min": "-4.5"}),
    ("follow", {"d_safe": "7.5", "v_max": "33.3", "v_cap": "30", "terminal_margin": "0.5",
                "vl_min": "1", "assume_margin": "0.25"}),
    ("platoon", {"d_max": "15", "vl_min": "12", "al_min": "-1.5"}),
    ("follow", {"assume": "vl >= 1", "guarantee": "gap >= 6 & v <= 35"}),
]


def _old_terminal_text(sc) -> str:
    """The terminal set as the text the scenario used to build and parse (an independent
    rendering of the same numbers)."""
    if sc.band:
        M, zeta = sc.band_invariant()
        mid = (Fraction(repr(sc.d_safe)) + Fraction(repr(sc.d_max))) / 2
        parts = []
        for (me, mr), z in zip(M, zeta, strict=True):
            lin = f"{me}*gap + {mr}*vl + {-mr}*v"
            parts += [f"{lin} <= {z + me * mid}", f"{lin} >= {-z + me * mid}"]
        return " & ".join(parts)
    T = Fraction(1, sc.policy_frequency)
    cT = -sc.system().B_exact[0][0] / T
    bT = -Fraction(repr(sc.a_min)) * T
    D = Fraction(repr(sc.d_safe)) + Fraction(repr(sc.terminal_margin))
    k = Fraction(1, 10**8)
    return (f"v <= {number_text(sc.v_cap)} & G[0,{sc.tail_steps}]((v >= 0 -> gap >= {D}) & "
            f"(v >= {-bT} & v < 0 -> gap + {cT - k}*v >= {D + k * bT}))")


@pytest.mark.parametrize("name, settings", VARIANTS)
def test_spec_asts_are_what_their_text_parses_to(name, settings):
    sc = get_scenario(name).with_settings(settings)
    spec = sc.spec()
    assert spec.guarantee == parse(sc.guarantee_text)
    assert spec.judge == parse(sc.phi_text)
    assert spec.phi == parse(sc.phi_text)
    assert spec.terminal == parse(_old_terminal_text(sc)) == sc.terminal
    planned = sc.assume or sc.assume_text.replace(
        number_text(sc.vl_min - sc.assume_margin), number_text(sc.vl_min)).replace(
        number_text(sc.vl_max + sc.assume_margin), number_text(sc.vl_max))
    assert spec.assume == parse(planned)
    assert sc.phi_text == f"{sc.assume_text} -> ({sc.guarantee_text})"


def test_the_bundled_texts_are_the_documented_ones():
    assert get_scenario("follow").phi_text == "vl >= -1 -> (gap >= 5 & v >= 0 & v <= 40)"
    assert get_scenario("platoon").phi_text == \
        "vl >= 9 & vl <= 31 -> (gap >= 8 & gap <= 14 & v >= 0 & v <= 40)"


def test_an_implication_assumption_stays_whole():
    sc = get_scenario("follow").with_settings({"assume": "vl <= 0 -> vl >= 0"})
    assert sc.phi_text == "(vl <= 0 -> vl >= 0) -> (gap >= 5 & v >= 0 & v <= 40)"
    assert sc.spec().judge == parse(sc.phi_text)
    assert sc.spec().judge.lhs == parse("vl <= 0 -> vl >= 0")


def test_d_max_selects_the_family():
    follow, platoon = get_scenario("follow"), get_scenario("platoon")
    assert type(follow.family) is GapSpec and type(platoon.family) is BandSpec
    assert follow.spec().tail == (follow.a_min,) and follow.spec().feedback is None
    assert platoon.spec().tail is None and platoon.spec().feedback is not None
    off = platoon.with_settings({"d_max": "0"})
    assert type(off.family) is GapSpec and off.phi_text.startswith("vl >= 9 -> (gap >= 8 &")
    assert off.d_max == 0.0 and off.v_cap == GapSpec.v_cap  # the gap spec's default
    with pytest.raises(ProblemError, match="no gap band"):
        follow.band_invariant()
    on = follow.with_settings({"d_max": "12", "gap0": "8", "al_min": "-2", "al_max": "2",
                               "vl_min": "10", "vl_max": "30", "lead_speed0": "20"})
    assert type(on.family) is BandSpec and on.family.d_max == 12.0 == on.d_max
    assert on.phi_text == "vl >= 9 & vl <= 31 -> (gap >= 5 & gap <= 12 & v >= 0 & v <= 40)"
    # the keys the band does not read are checked, then dropped: the flat view shows defaults
    assert follow.with_settings({"v_cap": "30", "d_max": "0"}).v_cap == 30.0
    assert platoon.with_settings({"v_cap": "30"}) == platoon and platoon.v_cap == 35.0
    with pytest.raises(ProblemError, match=r"v_cap must be in \(0"):
        platoon.with_settings({"v_cap": "0"})
    # the band reads no v_cap, so it does not bound v_max; the gap spec's does
    assert platoon.with_settings({"v_max": "32"}).v_max == 32.0
    with pytest.raises(ProblemError, match="v_cap .35 m/s. must be <= v_max") as exc:
        platoon.with_settings({"v_max": "32", "d_max": "0"})
    assert exc.value.key == "v_cap"


def test_a_file_based_on_platoon_can_drop_the_band(tmp_path):
    f = _write(tmp_path, '[scenario]\nbase = "platoon"\n[spec]\nd_max = 0\nv_cap = 30\n')
    sc = load_scenario_file(f)
    assert type(sc.family) is GapSpec and sc.v_cap == 30.0 and sc.d_safe == 8.0
    assert sc == get_scenario("platoon").with_settings({"d_max": "0", "v_cap": "30"}) \
        .replace(name="mine")


@pytest.mark.parametrize("name, settings", [*((n, {}) for n in BUNDLED), *VARIANTS])
def test_parts_and_flat_settings_name_the_same_scenario(name, settings):
    sc = get_scenario(name).with_settings(settings)
    assert Scenario.from_parts(sc.name, world=sc.world, spec=sc.family,
                               controller=sc.controller, adversary=sc.lead) == sc
    flat = sc.to_dict()
    assert list(flat) == ["name", *FLAT] and Scenario.from_dict(flat) == sc
    assert pickle.loads(pickle.dumps(sc)) == sc
    for table, attr in PART_ATTRS.items():
        part = getattr(sc, attr)
        for f, key in flat_names(type(part)).items():
            assert getattr(part, f) == flat[key] == getattr(sc, key)
            assert TABLE_KEYS[table][f] == key and FLAT[key] == (attr, f)
    assert sc.dynamics.period == sc.period


def test_flat_settings_are_read_only_aliases():
    sc = get_scenario("follow")
    assert sc.adversary == sc.lead.name == "worst-case" and sc.gap0 == sc.world.gap0
    assert sc.adversary_start == sc.lead.start and sc.horizon == sc.controller.horizon
    assert "gap0" in dir(sc)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.gap0 = 3.0
    with pytest.raises(AttributeError, match="'nope'"):
        sc.nope  # noqa: B018
    assert sc.replace(gap0=20.0) == sc.with_settings({"gap0": "20"})
    with pytest.raises(ProblemError, match="unknown setting.s. nope") as exc:
        Scenario.from_dict({"gap0": 20.0, "nope": 1})
    assert exc.value.key == "nope"
    with pytest.raises(ProblemTypeError, match="gap0 must be a number"):
        Scenario.from_dict({"gap0": "20"})
    with pytest.raises(ProblemTypeError, match="world must be a WorldSettings"):
        Scenario(world=ControllerSettings())
    with pytest.raises(ProblemError, match=r"\[gap0\].*gap0 must be in"):
        Scenario(world=WorldSettings(gap0=-1.0))
    assert Scenario.from_parts("x", adversary=AdversarySettings(start=3)).adversary_start == 3


def test_part_defaults_are_the_scenarios():
    default = Scenario()
    for cls in (GapSpec, BandSpec, WorldSettings, ControllerSettings, AdversarySettings):
        for f in fields(cls):
            key = flat_names(cls)[f.name]
            if key != "d_max":  # the band's own default; a Scenario's 0 is "no band"
                assert f.default == getattr(default, key), (cls.__name__, f.name)
    assert set(FLAT) == {k for keys in TABLE_KEYS.values() for k in keys.values()}
    assert [f.name for f in fields(Scenario)] == ["name", *PART_ATTRS.values()]


def test_dotted_settings_are_the_flat_ones():
    sc = get_scenario("follow")
    assert sc.with_settings({"adversary.start": "3", "world.gap0": "20",
                             "controller.horizon": "5", "spec.d_safe": "6"}) == \
        sc.with_settings({"adversary_start": "3", "gap0": "20", "horizon": "5",
                          "d_safe": "6"})
    with pytest.raises(ProblemError, match="unknown setting 'world.nope'"):
        sc.with_settings({"world.nope": "1"})


def _write(tmp_path, text):
    f = tmp_path / "mine.toml"
    f.write_text(text)
    return f


def test_file_tables_are_the_flat_keys(tmp_path):
    tables = _write(tmp_path, '[scenario]\nbase = "follow"\n[world]\ngap0 = 20\nsteps = 7\n'
                    '[controller]\nhorizon = 5\n[adversary]\nname = "hard-brake"\nstart = 3\n'
                    '[spec]\nd_safe = 6\nguarantee = " gap >= 6 "\n')
    flat = get_scenario("follow").with_settings({
        "gap0": "20", "steps": "7", "horizon": "5", "adversary": "hard-brake",
        "adversary_start": "3", "d_safe": "6"})
    got = load_scenario_file(tables)
    assert got == Scenario.from_dict({**flat.to_dict(), "name": "mine", "guarantee": "gap >= 6"})


@pytest.mark.parametrize("text, key, err", [
    ('[scenario]\ngap0 = 20\n[world]\ngap0 = 21\n', "world.gap0", "set twice"),
    ('[world]\nnope = 1\n', "world.nope", "[world] takes steps"),
    ('[controller]\nhorizon = "5"\n', "controller.horizon", "expected a int"),
    ('[adversary]\nadversary = "random"\n', "adversary.adversary", "takes name, start"),
    ('[spec]\nv_cap = 50.0\n', "spec.v_cap", "v_cap (50 m/s) must be <= v_max"),
    ('[spec]\nassume = 3\n', "spec.assume", "expected STL text"),
    ('world = 3\n', "world", "must be a table"),
])
def test_bad_tables_name_the_table_and_key(tmp_path, text, key, err):
    f = _write(tmp_path, text)
    with pytest.raises(ProblemError) as exc:
        load_scenario_file(f)
    assert exc.value.key == key and err in str(exc.value) and str(f) in str(exc.value)
    if "expected" in err or "table" in err:
        assert isinstance(exc.value, ProblemTypeError)


def test_bundled_files_are_read_on_first_use():
    code = ("import scenarios.library as L\n"
            "assert not L.SCENARIOS._loaded\n"
            "L.get_scenario('platoon')\n"
            "assert list(L.SCENARIOS._loaded) == ['platoon'], L.SCENARIOS._loaded\n")
    subprocess.run([sys.executable, "-c", code], check=True)


# ============================================================================ controllers

class _Recorder:
    """A user controller with the optional methods: brakes gently, records what it sees."""

    def __init__(self):
        self.seeds, self.seen = [], []

    def reset(self, seed):
        self.seeds.append(seed)

    def act(self, observation):
        return -0.5

    def observe(self, u_applied, observation):
        self.seen.append((u_applied, observation.copy()))


RECORDER = _Recorder()


def test_every_controller_is_an_ego_controller():
    sc = get_scenario("follow").with_settings({"steps": "2"})
    world = sc.make_world(0)
    try:
        assert isinstance(make_controller("rhc", sc, world), RhcController)
        assert isinstance(make_controller("idm", sc, world), IdmController)
        user = make_controller(f"{__name__}:RECORDER", sc, world)
        assert isinstance(user, UserController) and user.inner is RECORDER
        for c in (RhcController, IdmController, UserController):
            assert all(callable(getattr(c, m)) for m in ("reset", "act", "observe"))
        assert isinstance(user, EgoController)
    finally:
        world.close()
    with pytest.raises(ProblemError, match="needs plant 'highway'"):
        make_controller("idm", sc.with_settings({"plant": "model"}), None)
    with pytest.raises(ProblemError, match="unknown controller 'nope'"):
        make_controller("nope", sc, None)


def test_a_user_controller_observes_what_the_run_applied():
    RECORDER.seeds.clear()
    RECORDER.seen.clear()
    sc = get_scenario("follow").with_settings({"steps": "4", "plant": "model"})
    r = run_episode(sc, 5, controller=f"{__name__}:RECORDER", adversary="hard-brake")
    assert RECORDER.seeds == [5] and r.verdicts == ["user"] * 4
    assert [u for u, _ in RECORDER.seen] == list(r.u) == [-0.5] * 4
    assert np.array_equal(np.array([x for _, x in RECORDER.seen]), r.states[1:])


PLATOON_FLAT = """\
[scenario]
name = "platoon"
steps = 100
gap0 = 11.0
ego_speed0 = 20.0
lead_speed0 = 20.0
d_safe = 8.0
d_max = 14.0
vl_min = 10.0
vl_max = 30.0
al_min = -2.0
al_max = 2.0
v_target = 20.0
adversary = "worst-case"
adversary_start = 5
objective = "abs(gap - 11) + 0.1*abs(a)"
"""


def test_the_bundled_platoon_in_tables_is_its_flat_form(tmp_path):
    assert load_scenario_file(_write(tmp_path, PLATOON_FLAT)) == get_scenario("platoon")
