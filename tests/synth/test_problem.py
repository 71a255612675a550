"""Problem files: the shipped games load, and every mistake is reported with the file name and
the offending key (synth.problem.Problem.from_toml)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest

from synth.errors import ProblemError
from synth.problem import Problem
from synth.systems import Box, Choices

GAMES = Path(__file__).resolve().parents[2] / "scenarios" / "games"

GOOD = """\
description = "a 1-state game for the error tests"

[system]
states = ["x"]
inputs = ["u"]
disturbances = ["w"]
A = [[1]]
B = [[1]]
C = [[1]]
x0 = [0]

[bounds]
u = [-1, 1]
w = { choices = [0, 1] }

[spec]
horizon = 3
formula = "G[1,3](x >= -5 & x <= 5)"

[synth]
eps = 0.1
"""


def write(tmp_path, text: str, name: str = "game.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def load_error(tmp_path, text: str) -> tuple[ProblemError, str]:
    p = write(tmp_path, text)
    with pytest.raises(ProblemError) as info:
        Problem.from_toml(p)
    return info.value, str(p)


# --------------------------------------------------------------------------- shipped files


def test_rps_discrete_loads():
    p = Problem.from_toml(GAMES / "rps_discrete.toml")
    assert p.horizon == 1 and p.system.inputs == ("u",) and p.system.disturbances == ("w",)
    assert p.bounds["u"] == Choices((0, 1, 2)) and p.bounds["w"] == Choices((0, 1, 2))
    assert p.eps == Fraction(1, 4)
    assert p.source.endswith("rps_discrete.toml")


def test_rps_continuous_loads_with_lipschitz_one():
    p = Problem.from_toml(GAMES / "rps_continuous.toml")
    assert p.bounds["u"] == Box(0, 3) and p.bounds["w"] == Box(0, 3)
    assert p.lipschitz.L_u == 1 and p.lipschitz.L_w == 1  # as the paper's example computes
    assert p.eps == Fraction(1, 8)


def test_car_following_loads_exactly():
    p = Problem.from_toml(GAMES / "car_following.toml")
    assert p.horizon == 10
    assert p.system.states == ("gap", "v", "vl")
    assert p.x0 == (30, 20, 20) and all(isinstance(v, Fraction) for v in p.x0)
    assert p.system.B_exact[0][0] == Fraction(-133, 10000)  # exact, not a binary float
    assert p.bounds["a"] == Box(-6, 3) and p.bounds["al"] == Box(-6, 3)
    assert p.eps == Fraction(1, 10)


def test_good_template_loads(tmp_path):
    p = Problem.from_toml(write(tmp_path, GOOD))
    assert p.horizon == 3 and p.bounds["w"] == Choices((0, 1))


# --------------------------------------------------------------------------- mistakes

BAD = [
    # (what, replace old -> new, expected key, a phrase of the message)
    ("unknown top-level key", ('description = "a', 'colour = "red"\ndescription = "a'),
     "colour", "unknown key"),
    ("unknown key in [system]", ("x0 = [0]", "x0 = [0]\nD = [[1]]"), "system.D", "unknown key"),
    ("unknown key in [spec]", ("horizon = 3", "horizon = 3\nH = 3"), "spec.H", "unknown key"),
    ("unknown key in [synth]", ("eps = 0.1", "eps = 0.1\nepsilon = 2"), "synth.epsilon",
     "unknown key"),
    ("unknown key in a choices table", ("w = { choices", "w = { choice"), "bounds.w.choice",
     "unknown key"),
    ("unknown name in [bounds]", ("u = [-1, 1]", "u = [-1, 1]\nz = [0, 1]"), "bounds", "z"),
    ("missing bounds", ("u = [-1, 1]\n", ""), "bounds", "no bounds for u"),
    ("wrong shape of A", ("A = [[1]]", "A = [[1, 0]]"), "system.A", "shape"),
    ("wrong shape of B", ("B = [[1]]", "B = [[1], [2]]"), "system.B", "shape"),
    ("wrong shape of C", ("C = [[1]]", "C = [[1, 2]]"), "system.C", "shape"),
    ("non-number in A", ("A = [[1]]", 'A = [["one"]]'), "system.A", "not a finite number"),
    ("x0 of the wrong length", ("x0 = [0]", "x0 = [0, 1]"), "system.x0", "x0 has 2 entries"),
    ("lo > hi", ("u = [-1, 1]", "u = [1, -1]"), "bounds.u", "greater than"),
    ("inf bound", ("u = [-1, 1]", "u = [-inf, 1]"), "bounds.u", "finite"),
    ("nan bound", ("u = [-1, 1]", "u = [nan, 1]"), "bounds.u", "finite"),
    ("empty choices", ("choices = [0, 1]", "choices = []"), "bounds.w", "empty"),
    ("eps = 0", ("eps = 0.1", "eps = 0"), "synth.eps", "eps must be > 0"),
    ("eps < 0", ("eps = 0.1", "eps = -0.5"), "synth.eps", "eps must be > 0"),
    ("horizon 0", ("horizon = 3", "horizon = 0"), "spec.horizon", "horizon must be"),
    ("formula syntax error", ('"G[1,3](x >= -5 & x <= 5)"', '"G[1,3](x >= -5 & )"'),
     "spec.formula", "^"),
    ("unknown signal", ('"G[1,3](x >= -5 & x <= 5)"', '"G[1,3](x >= -5 & speed <= 5)"'),
     "spec.formula", "unknown signal(s) speed"),
    ("state read at H+1", ('"G[1,3](x >= -5 & x <= 5)"', '"G[1,4](x >= -5)"'),
     "spec.formula", "reads x at step 4"),
    ("input read at H", ('"G[1,3](x >= -5 & x <= 5)"', '"G[1,3](x >= -5) & F[3,3](u <= 1)"'),
     "spec.formula", "reads u at step 3"),
    ("disturbance read at H", ('"G[1,3](x >= -5 & x <= 5)"', '"G[0,3](w >= 0)"'),
     "spec.formula", "reads w at step 3"),
    ("formula not a string", ('"G[1,3](x >= -5 & x <= 5)"', "3"), "spec.formula", "string"),
    ("disturbances without C", ("C = [[1]]\n", ""), "system.C", "no matrix C"),
    ("missing A", ("A = [[1]]\n", ""), "system.A", "missing key"),
    ("missing formula", ('formula = "G[1,3](x >= -5 & x <= 5)"\n', ""), "spec.formula",
     "missing key"),
]


@pytest.mark.parametrize("what, change, key, phrase", BAD, ids=[b[0] for b in BAD])
def test_mistake_names_file_and_key(tmp_path, what, change, key, phrase):
    old, new = change
    assert old in GOOD, f"test template lacks {old!r}"
    err, path = load_error(tmp_path, GOOD.replace(old, new, 1))
    assert err.source == path
    assert err.key == key
    msg = str(err)
    assert msg.startswith(f"{path}: [{key}]: ")
    assert phrase in msg
    assert isinstance(err, ValueError)  # typed errors also inherit ValueError


def test_syntax_error_caret_points_at_the_fault(tmp_path):
    err, _ = load_error(tmp_path, GOOD.replace("x <= 5)", "x <= )"))
    lines = str(err).splitlines()
    text_line, caret_line = lines[-2], lines[-1]
    assert caret_line.strip() == "^"
    assert text_line[caret_line.index("^")] == ")"


@pytest.mark.parametrize("section", ["system", "bounds", "spec"])
def test_missing_section(tmp_path, section):
    lines, out, skip = GOOD.splitlines(keepends=True), [], False
    for ln in lines:
        if ln.startswith("["):
            skip = ln.strip() == f"[{section}]"
        if not skip:
            out.append(ln)
    err, path = load_error(tmp_path, "".join(out))
    assert err.key == section and err.source == path
    assert f"missing section [{section}]" in str(err)


def test_section_that_is_not_a_table(tmp_path):
    text = GOOD.replace("[bounds]\nu = [-1, 1]\nw = { choices = [0, 1] }\n", "")
    text = 'bounds = 3\n' + text
    err, _ = load_error(tmp_path, text)
    assert err.key == "bounds" and "must be a table" in str(err)


def test_not_toml(tmp_path):
    err, path = load_error(tmp_path, "this is = = not [toml")
    assert err.source == path
    assert str(err).startswith(f"{path}: not valid TOML")
    assert "line 1" in str(err)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ProblemError) as info:
        Problem.from_toml(path)
    assert info.value.source == str(path)
    assert str(info.value) == f"{path}: no such file"


def test_synth_options_are_kept(tmp_path):
    p = Problem.from_toml(write(tmp_path, GOOD.replace("eps = 0.1", 'eps = 0.1\nmethod = "naive"')))
    assert p.options == {"method": "naive"}
