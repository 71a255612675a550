"""Shared test settings.

Hypothesis: no per-example deadline (the 2-core CI machine's timing is not a property of the
code); under CI (``CI`` set, as ``.ci/run`` runs) examples are derandomized so a red CI run
reproduces exactly.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


@pytest.fixture(autouse=True, scope="session")
def _audit_every_written_run():
    """Every receding-horizon run a test writes must pass ``rhsim audit`` (the certificates
    issue: the audit passes on every run the tests make)."""
    from scenarios.episode import EpisodeResult
    from scripts.audit import audit_run

    original = EpisodeResult.write

    def write(self, out):
        original(self, out)
        if self.records:
            report = audit_run(out)
            assert report.ok, f"audit of {out} failed: {report.failures}"

    EpisodeResult.write = write
    yield
    EpisodeResult.write = original
