"""Shared test settings.

Hypothesis: no per-example deadline (the 2-core CI machine's timing is not a property of the
code); under CI (``CI`` set, as ``.ci/run`` runs) examples are derandomized so a red CI run
reproduces exactly.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")
