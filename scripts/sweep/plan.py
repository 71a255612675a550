"""The plan of a sweep: every combination of a seed, a controller, an adversary and a grid
point is one :class:`Task`, validated up front (bad input raises before any episode runs)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from scripts.checks import MAX_SEED, UsageError, check_user_code
from scripts.sweep.schema import episode_key, setting_params

#: Episodes of one sweep (seeds x adversaries x grid points): each is a closed-loop run of
#: seconds to minutes, and results.csv is rewritten whole on every resume.
MAX_EPISODES = 100_000


# ============================================================================ parsing


def parse_seeds(text: str) -> list[int]:
    """``A:B`` (half-open), ``A:B:step``, ``A`` and comma lists of these, in order, without
    duplicates: ``"0:3,10"`` -> ``[0, 1, 2, 10]``."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            nums = [int(p) for p in part.split(":")]
        except ValueError:
            raise UsageError(f"--seeds {text!r}: {part!r} is not an integer, A:B or A:B:step")\
                from None
        if any(not 0 <= n <= MAX_SEED for n in nums[:2]):
            raise UsageError(f"--seeds {text!r}: {part!r}: seeds must be integers in "
                             f"0..{MAX_SEED}")
        if len(nums) == 1:
            seeds.append(nums[0])
            continue
        if len(nums) > 3 or (len(nums) == 3 and nums[2] <= 0):
            raise UsageError(f"--seeds {text!r}: {part!r} must be A:B or A:B:step with step >= 1")
        rng = range(*nums)
        if not rng:
            raise UsageError(f"--seeds {text!r}: {part!r} is empty (A:B is half-open, need A < B)")
        if len(seeds) + len(rng) > MAX_EPISODES:
            raise UsageError(f"--seeds {text!r}: {len(seeds) + len(rng)} seeds, over the limit "
                             f"of {MAX_EPISODES} episodes per sweep")
        seeds.extend(rng)
    return list(dict.fromkeys(seeds))


def parse_assignments(items: Iterable[str], option: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"{option} {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


# ============================================================================ the plan


@dataclass(frozen=True)
class Task:
    """One episode to run: everything :func:`scripts.sweep.episode.run_one` needs
    (picklable)."""

    scenario: object  # a Scenario (or a LaneChange), with the adversary, grid point and --set
    seed: int
    controller: str
    params: dict  # the key columns and every setting (canonical text)
    keep: str | None = None  # the episode's run directory (--keep-trajectories)
    user_timeout: float | None = None  # [s] the time guard of user code (None: the default)

    @property
    def key(self) -> tuple[str, ...]:
        return episode_key(self.params)


def episode_dir(params: dict) -> str:
    """A readable, unique directory name for an episode kept with --keep-trajectories."""
    import re

    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:8]
    ctrl = params["controller"].rsplit("/", 1)[-1]
    name = f"{ctrl}_{params['adversary'].rsplit('/', 1)[-1]}_seed{params['seed']}"
    name = re.sub(r"[^A-Za-z0-9.=+-]+", "_", name)[:80]
    return f"{name}_{digest}"


@dataclass
class Plan:
    """A validated sweep: the base scenario and the episodes, in key order."""

    scenario_name: str
    grid_keys: list[str]
    grid_values: dict[str, list[str]]
    adversaries: list[str]
    seeds: list[int]
    controller: str  # the controllers, comma-separated
    tasks: list[Task]
    controllers: list[str] = field(default_factory=list)
    kind: str = "gap"  # "lane-change": scenarios.lanechange's episodes and columns

    def label(self, controller: str, adversary: str) -> str:
        """The row label of a group: the adversary, with the controller when several."""
        if len(self.controllers) <= 1:
            return adversary
        return f"{controller.rsplit('/', 1)[-1]} vs {adversary}"  # a user file by its name

    @property
    def labels(self) -> list[str]:
        cs = self.controllers or [self.controller]
        return [self.label(c, a) for c in cs for a in self.adversaries]


def make_plan(scenario_name: str, *, seeds: Sequence[int], adversaries: Sequence[str] | None,
              grid: dict[str, list[str]] | None = None, settings: dict[str, str] | None = None,
              controller: str | Sequence[str] = "rhc", keep: str | Path | None = None,
              user_timeout: float | None = None) -> Plan:
    """Validate everything up front (bad input raises ProblemError/UsageError, exit 2) and
    list the episodes: seeds x adversaries x grid points (grid keys in the order given).
    ``user_timeout`` [s] is the time guard of each call into user code (default
    ``scenarios.controllers.USER_TIMEOUT_S``)."""
    from scenarios.lanechange import is_lane_change
    from scenarios.library import resolve_scenario

    grid, settings = dict(grid or {}), dict(settings or {})
    from scenarios.controllers import check_user_timeout

    if user_timeout is not None:
        user_timeout = check_user_timeout(user_timeout)
    if is_lane_change(str(scenario_name)):
        if user_timeout is not None:
            raise UsageError("--user-timeout: lane-change takes no user code (controllers "
                             "rhc, idm; its own adversaries)")
        return _lane_change_plan(scenario_name, seeds, adversaries, grid, settings,
                                 controller, keep)
    ctrls = _controllers(controller)
    base = resolve_scenario(scenario_name).with_settings(settings)
    advs = _adversaries(adversaries, base.adversary)
    for c in ctrls:
        for a in advs:
            # a bad reference fails now, not in every episode
            check_user_code(base, c, a, user_timeout)
    canon = _grid(base, grid, settings)
    _check_size(len(seeds), len(advs), canon, len(ctrls))
    tasks = _tasks(base, seeds, ctrls, advs, canon, keep, user_timeout)
    return Plan(base.name, list(canon), canon, advs, list(seeds), ",".join(ctrls), tasks,
                ctrls)


def _lane_change_plan(scenario_name, seeds, adversaries, grid, settings, controller,
                      keep) -> Plan:
    """The plan of a lane-change sweep (:mod:`scenarios.lanechange`): its controllers (the
    loop ``rhc`` and the IDM+MOBIL baseline ``idm``), its car-1 adversaries, its settings."""
    from scenarios.lanechange import BUNDLED_FILE, LANE_CHANGE_ADVERSARIES, load_lane_change
    from scripts.sweep.schema import LANE_CHANGE

    ctrls = [c.strip() for c in controller.split(",")] if isinstance(controller, str) \
        else [str(c).strip() for c in controller]
    if not ctrls or any(not c for c in ctrls) or len(set(ctrls)) != len(ctrls):
        raise UsageError(f"--controller {controller!r}: expected NAME[,NAME...] without "
                         "empty or repeated names")
    for c in ctrls:
        if c not in ("rhc", "idm"):
            raise UsageError(f"unknown controller {c!r} for lane-change; known: rhc, idm "
                             "(user code drives the car-following scenarios only)")
    path = BUNDLED_FILE if scenario_name == "lane-change" else scenario_name
    base = load_lane_change(path)
    if settings:
        base = base.with_settings(settings)
    advs = list(adversaries) if adversaries else [base.adversary]
    if advs == ["all"]:
        advs = list(LANE_CHANGE_ADVERSARIES)
    for a in advs:
        if a not in LANE_CHANGE_ADVERSARIES:
            raise UsageError(f"unknown adversary {a!r} for lane-change; known adversaries: "
                             f"{', '.join(LANE_CHANGE_ADVERSARIES)} (or all)")
    if len(set(advs)) != len(advs):
        raise UsageError(f"--adversary: {', '.join(advs)} names one twice")
    canon = _grid(base, grid, settings)
    _check_size(len(seeds), len(advs), canon, len(ctrls))
    tasks = _tasks(base, seeds, ctrls, advs, canon, keep, None)
    return Plan(base.name, list(canon), canon, advs, list(seeds), ",".join(ctrls), tasks,
                ctrls, LANE_CHANGE)


def _controllers(controller: str | Sequence[str]) -> list[str]:
    """The controllers' names or user references (a file made absolute), each known."""
    from scenarios.controllers import is_user_ref
    from scenarios.episode import CONTROLLERS

    ctrls = [c.strip() for c in controller.split(",")] if isinstance(controller, str) \
        else [str(c).strip() for c in controller]
    if not ctrls or any(not c for c in ctrls) or len(set(ctrls)) != len(ctrls):
        raise UsageError(f"--controller {controller!r}: expected NAME[,NAME...] without "
                         "empty or repeated names")
    ctrls = [_user_path(c) for c in ctrls]
    for c in ctrls:
        if c not in CONTROLLERS and not is_user_ref(c):
            raise UsageError(f"unknown controller {c!r}; known: {', '.join(CONTROLLERS)}, or "
                             "your own module:attr or path/to/file.py:attr")
    return ctrls


def _adversaries(adversaries: Sequence[str] | None, default: str) -> list[str]:
    """The adversaries (``["all"]``: every known one; none: the scenario's), each known."""
    from scenarios.controllers import is_user_ref
    from scenarios.episode import adversary_names

    known = adversary_names()
    advs = list(adversaries) if adversaries else [default]
    if advs == ["all"]:
        advs = known
    advs = [_user_path(a) for a in advs]
    for a in advs:
        if a not in known and not is_user_ref(a):
            raise UsageError(f"unknown adversary {a!r}; known adversaries: "
                             f"{', '.join(known)} (or all, or your own module:attr)")
    return advs


def _grid(base, grid: dict[str, list[str]], settings: dict[str, str]) -> dict[str, list[str]]:
    """The grid's values in their canonical text (as the scenario reads them back)."""
    if "adversary" in grid:
        raise UsageError("use --adversary NAME,... (or all) rather than --grid adversary=...")
    both = sorted(set(grid) & set(settings))
    if both:
        raise UsageError(f"{', '.join(both)} given both with --grid and --set")
    canon: dict[str, list[str]] = {}
    for key, values in grid.items():
        if not values or any(v == "" for v in values):
            raise UsageError(f"--grid {key}: expected KEY=V1,V2,... with non-empty values")
        canon[key] = []
        for v in values:
            s = base.with_settings({key: v})  # unknown keys list the known ones
            c = str(getattr(s, key))
            if c in canon[key]:
                raise UsageError(f"--grid {key}: value {v!r} given twice")
            canon[key].append(c)
    return canon


def _check_size(n_seeds: int, n_advs: int, canon: dict[str, list[str]], n_ctrls: int) -> None:
    n = n_seeds * n_advs * math.prod(len(v) for v in canon.values())
    if n > MAX_EPISODES:
        raise UsageError(f"{n} episodes ({n_seeds} seeds x {n_advs} adversaries x grid), "
                         f"over the limit of {MAX_EPISODES} per sweep")
    n *= n_ctrls
    if n > MAX_EPISODES:
        raise UsageError(f"{n} episodes (x {n_ctrls} controllers), over the limit of "
                         f"{MAX_EPISODES} per sweep")


def _tasks(base, seeds, ctrls, advs, canon, keep, user_timeout=None) -> list[Task]:
    """Every episode in key order: seed, controller, adversary, grid point."""
    keys = list(canon)
    tasks = []
    for seed in seeds:
        for ctrl in ctrls:
            for adv in advs:
                for point in itertools.product(*(canon[k] for k in keys)):
                    sc = base.with_settings({"adversary": adv,
                                             **dict(zip(keys, point, strict=True))})
                    params = {"scenario": base.name, "seed": str(seed), "adversary": adv,
                              "controller": ctrl, **setting_params(sc)}
                    kdir = None if keep is None else str(Path(keep) / episode_dir(params))
                    tasks.append(Task(sc, int(seed), ctrl, params, kdir, user_timeout))
    return tasks


def _user_path(ref: str) -> str:
    """A user reference ``file.py:attr`` with the file made absolute (workers may run
    elsewhere); names and ``module:attr`` unchanged."""
    where, sep, attr = ref.rpartition(":")
    if sep and (where.endswith(".py") or "/" in where) and Path(where).is_file():
        return f"{Path(where).resolve()}:{attr}"
    return ref
