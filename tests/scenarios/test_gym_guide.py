"""docs/guide.md section 4 (gymnasium) runs as written: each python block (after the first
block's imports, as a reader types them into one session), checked for what its comments say
it prints or writes."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "guide.md"
IMPORTS = "import gymnasium as gym\nimport scenarios  # noqa: F401  (registers the ids)\n"


def section_blocks(number: int) -> list[str]:
    text = GUIDE.read_text()
    start = text.index(f"\n## {number}. ")
    end = text.index("\n## ", start + 1)
    return re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)


BLOCKS = section_blocks(4)


def _has_moviepy() -> bool:
    if importlib.util.find_spec("moviepy") is None:
        return False
    from importlib.metadata import version

    return int(version("moviepy").split(".")[0]) >= 2


def test_the_section_has_its_examples():
    assert len(BLOCKS) == 6 and BLOCKS[0].startswith(IMPORTS)
    for what in ("config=", "configure(", "options=", "normalize_action=True", "make_vec",
                 "RecordVideo", "FollowWorld-v0"):
        assert any(what in b for b in BLOCKS), what


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_the_guides_gymnasium_example_runs(i, tmp_path, monkeypatch, capsys):
    block = BLOCKS[i]
    if "RecordVideo" in block and not _has_moviepy():
        pytest.skip("RecordVideo needs moviepy >= 2: pip install -e '.[video]'")
    monkeypatch.chdir(tmp_path)  # RecordVideo writes videos/ here
    namespace: dict = {}
    exec(compile(IMPORTS, "imports", "exec"), namespace)
    exec(compile(block, f"docs/guide.md section 4, block {i + 1}", "exec"), namespace)
    out = capsys.readouterr().out
    if i == 0:  # the first loop: the policy keeps phi against the worst-case adversary
        held, rho, gap = out.split()
        assert held == "True" and float(rho) >= 0 and float(gap) > 5.0
    if "configure" in block:
        lines = out.splitlines()
        assert lines[0] == "hard-brake [20. 25. 25.]" and lines[1] == "[15. 25. 25.]"
        assert lines[2].startswith("[gap_0]: unknown setting 'gap_0' in options")
    if "normalize_action=True" in block:
        assert out.split("\n")[0] == "Box(-1.0, 1.0, (1,), float32) 3.0"
    if "make_vec" in block:
        assert namespace["obs"].shape == (2, 3)
    if "RecordVideo" in block:
        assert (tmp_path / "videos" / "rl-video-episode-0.mp4").stat().st_size > 0
    if "FollowWorld" in block:
        gap, v, vl = (float(x) for x in out.strip(" []\n").split())
        T = 0.2
        assert v == pytest.approx(25.0 - 1.5 * T) and vl == pytest.approx(25.0 - 2.0 * T)
        # the exact model: gap' = gap + T (vl - v) + c T^2 (al - a), c = (N - 1) / (2 N), N = 3
        assert gap == pytest.approx(20.0 + (1 / 3) * T * T * (-2.0 + 1.5), abs=1e-7)


def test_steps_is_not_a_setting_of_the_raw_world():
    """What the guide says of rhsim/FollowWorld-v0: highway-env's config, not settings."""
    import gymnasium as gym

    import scenarios  # noqa: F401

    with pytest.raises(TypeError, match="steps"):
        gym.make("rhsim/FollowWorld-v0", steps=5)
