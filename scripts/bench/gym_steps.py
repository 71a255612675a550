"""Benchmark: gymnasium environment steps per second, per scenario id and adversary.

Run as ``python -m scripts.bench.gym_steps`` (``--help`` for options). Each row runs one
environment (:class:`scenarios.gym_env.ScenarioEnv`, made with ``gym.make``) for a number of
steps under the guide's headway law (a policy that keeps the episodes going; a reset when one
ends is not timed) and reports the steps per second of ``env.step``. The worst-case adversary
asks Z3 for the lead's worst move every step (:func:`synth.oracles.worst_disturbance`); the
others are a few lines of numpy. The last rows run ``gym.make_vec(..., vectorization_mode=
"async")``: the steps of all sub-environments per second of ``venv.step``.

The figures are printed and written to the section "## gymnasium environment steps per second"
of ``BENCHMARKS.md`` (other sections are left alone).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import scenarios  # noqa: F401  (registers the ids)
from scripts.bench.harness import code_version, load_average, machine, parser, publish, table

SECTION = "## gymnasium environment steps per second"

#: (id, adversary or None for the scenario's own, plant, steps timed)
ROWS = [
    ("rhsim/Follow-v0", None, "highway", 150),
    ("rhsim/Follow-v0", "hard-brake", "highway", 3000),
    ("rhsim/Follow-v0", "stop-and-go", "highway", 3000),
    ("rhsim/Follow-v0", "random", "highway", 3000),
    ("rhsim/Follow-v0", "random", "model", 3000),
    ("rhsim/StopAndGo-v0", None, "highway", 3000),
    ("rhsim/CutIn-v0", None, "highway", 3000),
    ("rhsim/Platoon-v0", None, "highway", 150),
]
VEC_ROWS = [("rhsim/Follow-v0", None, 2, 100), ("rhsim/Follow-v0", "random", 2, 3000)]


def policy(obs: np.ndarray) -> np.ndarray:
    """The guide's headway law: ``a = 0.5 (gap - 10 - 1.5 v) + (vl - v)``, clipped."""
    gap, v, vl = obs[..., 0], obs[..., 1], obs[..., 2]
    return np.clip(0.5 * (gap - 10 - 1.5 * v) + (vl - v), -6.0, 3.0)[..., None].astype(np.float32)


def _kwargs(adversary, plant) -> dict:
    kw = {"plant": plant}
    if adversary is not None:
        kw["adversary"] = adversary
    return kw


def single(env_id: str, adversary, plant: str, steps: int) -> tuple[str, float, float]:
    """(the adversary that ran, steps per wall-clock second of env.step, steps per CPU
    second of this process: the environment, Z3 included, runs in it on one thread, so the
    CPU figure is what an idle core would give)."""
    env = gym.make(env_id, **_kwargs(adversary, plant))
    obs, _ = env.reset(seed=0)
    wall, cpu, seed = 0.0, 0.0, 0
    for _ in range(steps):
        t0, c0 = time.perf_counter(), time.process_time()
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        if terminated or truncated:
            seed += 1
            obs, _ = env.reset(seed=seed)
    name = env.unwrapped.scenario.adversary
    env.close()
    return name, steps / wall, steps / cpu


def vectorised(env_id: str, adversary, n: int, steps: int) -> tuple[str, float]:
    """(the adversary, sub-environment steps per second of venv.step); autoreset is on."""
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="async",
                        **_kwargs(adversary, "highway"))
    obs, _ = venv.reset(seed=list(range(n)))
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = venv.step(policy(obs))
    rate = n * steps / (time.perf_counter() - t0)
    name = adversary or scenarios_adversary(env_id)
    venv.close()
    return name, rate


def scenarios_adversary(env_id: str) -> str:
    from scenarios.gym_env import ENV_IDS
    from scenarios.library import get_scenario

    (name,) = [k for k, v in ENV_IDS.items() if v == env_id]
    return get_scenario(name).adversary


def main(argv=None) -> None:
    args = parser("gym_steps", __doc__).parse_args(argv)
    load0 = load_average()
    rows = []
    for env_id, adversary, plant, steps in ROWS:
        name, rate, cpu_rate = single(env_id, adversary, plant, steps)
        own = "" if adversary else " (its own)"
        rows.append((f"`{env_id}`", f"{name}{own}", plant, "1", steps, f"{rate:,.0f}",
                     f"{cpu_rate:,.0f}"))
        print(*rows[-1], flush=True)
    for env_id, adversary, n, steps in VEC_ROWS:
        name, rate = vectorised(env_id, adversary, n, steps)
        own = "" if adversary else " (its own)"
        rows.append((f"`{env_id}`", f"{name}{own}", "highway", f"{n} (async)", n * steps,
                     f"{rate:,.0f}", "-"))
        print(*rows[-1], flush=True)
    import os

    loaded = os.getloadavg()[0] > (os.cpu_count() or 1) if hasattr(os, "getloadavg") else False
    caveat = (" The load exceeded the cores during this run: the wall-clock figures, the "
              "vector rows' above all (processes that wait for a core), are below what an idle "
              "machine gives; the CPU figures are not." if loaded else "")
    text = "\n".join([
        SECTION, "",
        f"Command: `python -m scripts.bench.gym_steps`; {code_version()}. Machine: {machine()}; "
        f"load average (1 / 5 / 15 min) {load0} at the start, {load_average()} at the end "
        "(other work was running: the figures are what a shared machine gives).", "",
        "Steps per second of `env.step` under the guide's headway law (resets not timed), "
        "per wall-clock second and per CPU second of the process (the environment, Z3 "
        "included, runs in it on one thread: the CPU figure is what an idle core gives); "
        "the vector rows count the steps of all sub-environments per wall-clock second of "
        "`venv.step` "
        "(`gym.make_vec(ID, num_envs=N, vectorization_mode=\"async\")`, one process each). "
        "The worst-case adversary asks Z3 for the lead's worst move every step: for RL "
        "training pick a fast one (`adversary=\"random\"`, `\"hard-brake\"`, "
        "`\"stop-and-go\"`) and keep `worst-case` for evaluation (docs/guide.md, section 4)."
        + caveat,
        "",
        table(["id", "adversary", "plant", "envs", "steps", "steps/s (wall)", "steps/s (CPU)"],
              rows, "lllrrrr"),
    ])
    publish(SECTION, text, args)


if __name__ == "__main__":
    main()
