"""pytest helpers for your own scenarios, controllers and adversaries.

.. code-block:: python

    # test_my_scenario.py
    from scenarios.testing import assert_safe, parametrize, run

    @parametrize(seeds=range(3), adversaries=["hard-brake", "worst-case"])
    def test_my_scenario_is_safe(seed, adversary):
        result = run("my_scenario.toml", seed, adversary=adversary, steps=20, horizon=5)
        assert_safe(result)

:func:`run` runs one episode (:func:`scenarios.episode.run_episode`) of a bundled scenario, a
scenario file or a :class:`~scenarios.library.Scenario`, with settings as keywords;
:func:`assert_safe` fails with a readable message (which step, what went wrong) when the run
collided, violated ``phi`` or, with ``certified=True``, had an uncertified step;
:func:`parametrize` is ``pytest.mark.parametrize("seed, adversary", ...)`` over every
combination, with readable test ids.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import numpy as np

__all__ = ["assert_safe", "cases", "parametrize", "run"]


def run(scenario="follow", seed: int = 0, *, adversary: str | None = None,
        controller: str = "rhc", **settings):
    """One episode of ``scenario`` (a bundled name, a ``FILE.toml`` or a Scenario) with
    ``settings`` applied (``steps=20``, ``gap0=25``, ...): an
    :class:`scenarios.episode.EpisodeResult`."""
    from .episode import run_episode
    from .library import Scenario, resolve_scenario

    sc = scenario if isinstance(scenario, Scenario) else resolve_scenario(scenario)
    if settings:
        sc = sc.with_settings({k: str(v) for k, v in settings.items()})
    return run_episode(sc, seed, controller=controller, adversary=adversary)


def assert_safe(result, *, certified: bool = False, min_robustness: float = 0.0) -> None:
    """Fail (``AssertionError``) unless the episode ``result`` was safe: no collision,
    ``phi`` held at every step with robustness ``>= min_robustness`` and, with
    ``certified=True``, every step was certified (no fallback, no uncertified controller)."""
    who = (f"{result.scenario.name} (seed {result.seed}, controller {result.controller}, "
           f"adversary {result.adversary})")
    problems = []
    if result.collided:
        problems.append(f"collision after {result.steps} steps (gap "
                        f"{float(result.states[-1, 0]):.2f} m)")
    rho = np.asarray(result.robustness_so_far)
    if len(rho) and rho[-1] < min_robustness:
        k = int(np.argmax(rho < min_robustness))
        problems.append(f"robustness {float(rho[-1]):.3g} < {min_robustness:g}: "
                        f"G({result.scenario.phi_text}) first fails by step {k} "
                        f"(t = {float(result.times[k + 1]):.1f} s)")
    if not result.feasible_start:
        problems.append("no safe controller was proven from the start state")
    if certified:
        bad = [k for k, v in enumerate(result.verdicts)
               if v not in ("dominant", "reactive", "shifted")]
        if bad:
            problems.append(f"{len(bad)} uncertified step(s), the first at step {bad[0]} "
                            f"({result.verdicts[bad[0]]})")
    if problems:
        raise AssertionError(f"{who} is not safe: " + "; ".join(problems))


def cases(seeds: Iterable[int] = range(3),
          adversaries: Iterable[str] | None = None) -> list[tuple[int, str | None]]:
    """Every (seed, adversary) pair; ``adversaries=None`` is the scenario's own (None)."""
    advs = [None] if adversaries is None else list(adversaries)
    return [(int(s), a) for s, a in itertools.product(seeds, advs)]


def parametrize(seeds: Iterable[int] = range(3), adversaries: Iterable[str] | None = None):
    """``pytest.mark.parametrize("seed, adversary", cases(seeds, adversaries))`` with ids
    such as ``seed1-hard-brake``."""
    import pytest

    cs = cases(seeds, adversaries)
    ids = [f"seed{s}-{a or 'default'}".replace("/", "_") for s, a in cs]
    return pytest.mark.parametrize("seed, adversary", cs, ids=ids)
