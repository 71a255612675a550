"""Refactors keep behaviour: the closed-loop trajectories of the bundled scenarios (every
column of ``trajectory.csv`` but latency) equal the recorded ones, float for float.

The oracle is the code as it was when ``tests/golden/*.csv`` were recorded
(``python -m tests.golden.record``); a change meant to alter what the controller does
re-records them and says so.
"""

from __future__ import annotations

import pytest

from tests.golden.record import CASES, HERE, case_id, run_case


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_trajectory_matches_the_recorded_one(case):
    expected = (HERE / f"{case_id(case)}.csv").read_text().splitlines()
    got = run_case(case).splitlines()
    assert len(got) == len(expected), (len(got), len(expected))
    for want, have in zip(expected, got, strict=True):
        assert have == want, f"first differing row:\n recorded {want}\n now      {have}"
