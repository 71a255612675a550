"""Driving scenarios: highway-env worlds, adversaries, scenario files, user code, gymnasium.

Importing the package registers one gymnasium id per bundled scenario (``rhsim/Follow-v0``,
``rhsim/StopAndGo-v0``, ``rhsim/CutIn-v0``, ``rhsim/Platoon-v0``) and the raw world's
(``rhsim/FollowWorld-v0``); see :mod:`scenarios.gym_env`. The registration names entry points
only: nothing heavy (highway-env, Z3) is imported until ``gym.make``.
"""

from .gym_env import ENV_IDS as ENV_IDS  # re-exported: the registered ids
from .gym_env import register_envs

register_envs()
