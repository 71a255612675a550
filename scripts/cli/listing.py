"""``rhsim list``: the bundled scenarios, the adversaries, the controllers and every scenario
setting with its unit, default and meaning (read from the field comments of the scenario's
parts, :mod:`scenarios.settings` and :mod:`scenarios.specs`, so the list cannot drift from the
code)."""

from __future__ import annotations

import inspect
import re

SECTIONS = ("scenarios", "adversaries", "controllers", "settings", "envs")

_FIELD = re.compile(r"^\s+(\w+): [\w| ]+ = .*?(?:#\s*(.*))?$")
_UNIT = re.compile(r"^\[([^\]]*)\]\s*(.*)$")


def _field_comments(cls) -> dict[str, str]:
    """A dataclass's field -> its line comment, over its class tree (the subclass wins)."""
    comments: dict[str, str] = {}
    for c in reversed(cls.__mro__[:-1]):
        try:
            for line in inspect.getsource(c).splitlines():
                m = _FIELD.match(line)
                if m:
                    comments[m.group(1)] = (m.group(2) or "").strip()
        except (OSError, TypeError):  # no source (a frozen install): names and defaults only
            pass
    return comments


def setting_docs() -> list[dict]:
    """One dict per flat scenario setting (:data:`scenarios.settings.FLAT`, in its order):
    ``name, type, default, unit, doc``; the default is :class:`~scenarios.library.Scenario`'s
    flat view, the doc its part's field comment."""
    from scenarios.library import Scenario
    from scenarios.settings import FLAT, PART_CLASSES

    comments = {attr: [_field_comments(c) for c in classes]
                for attr, classes in PART_CLASSES.items()}
    default = Scenario().to_dict()
    out = []
    for key, (attr, field) in FLAT.items():
        text = next((c[field] for c in comments[attr] if field in c), "")
        m = _UNIT.match(text)
        unit, doc = (m.group(1), m.group(2)) if m else ("", text)
        out.append({"name": key, "type": type(default[key]).__name__, "default": default[key],
                    "unit": "" if unit == "-" else unit, "doc": doc})
    return out


def _first_line(obj) -> str:
    """The first sentence of a docstring, without reST markup."""
    doc = " ".join((inspect.getdoc(obj) or "").split("\n\n")[0].split())
    doc = re.sub(r":\w+:`([^`]*)`", r"\1", doc).replace("``", "")
    doc = re.sub(r"^worst-case: ", "", doc)
    m = re.match(r"(.+?[.;:])(\s|$)", doc)
    return (m.group(1) if m else doc).rstrip(";:.")


def lines(section: str = "all") -> list[str]:
    from scenarios.adversaries import ADVERSARIES
    from scenarios.gym_env import ENV_IDS
    from scenarios.library import BUNDLED, BUNDLED_DIR

    out: list[str] = []
    if section in ("all", "scenarios"):
        out.append("scenarios (rhsim run NAME, or your own FILE.toml; files in "
                   f"{BUNDLED_DIR}):")
        for name in BUNDLED:
            text = (BUNDLED_DIR / f"{name}.toml").read_text().splitlines()
            about = text[0].lstrip("# ").split(":", 1)[-1].strip() if text else ""
            out.append(f"  {name:<14} {about}")
        out.append("  lane-change    the ego steers into lane 1 past a car the adversary drives "
                   "(its own episode, scenarios.lanechange: rhsim run, sweep and audit; "
                   "adversaries gap-closer (default), hard-brake, random, stop-and-go, "
                   "worst-case; controllers rhc, idm)")
    if section in ("all", "adversaries"):
        out.append("adversaries (--adversary NAME, or your own module:attr / file.py:attr):")
        for name in sorted(ADVERSARIES):
            out.append(f"  {name:<14} {_first_line(ADVERSARIES[name])}")
    if section in ("all", "controllers"):
        out += ["controllers (--controller NAME):",
                "  rhc            receding-horizon synthesis: each step certified by Z3 "
                "(rhsim audit re-checks)",
                "  idm            highway-env's Intelligent Driver Model (baseline, "
                "uncertified)",
                "  MODULE:ATTR    your own: a class or factory with act(observation) -> "
                "acceleration",
                "  FILE.py:ATTR   the same from a file (scenarios.controllers.Controller; "
                "uncertified, verdict 'user')"]
    if section in ("all", "settings"):
        out.append("settings (--set KEY=VALUE, or [scenario] KEY = VALUE in a scenario file; "
                   "defaults of `follow`):")
        for d in setting_docs():
            unit = f"[{d['unit']}]" if d["unit"] else ""
            out.append(f"  {d['name']:<22} {d['type']:<5} {d['default']!r:<14} {unit:<8} "
                       f"{d['doc']}")
    if section in ("all", "envs"):
        out.append("gymnasium ids (import scenarios; gym.make(ID)):")
        for name, env_id in ENV_IDS.items():
            out.append(f"  {env_id:<22} the {name} scenario, its adversary inside")
        out.append(f"  {'rhsim/LaneChange-v0':<22} the lane-change scenario, action "
                   "(acceleration, steering)")
    return out


def register(sub) -> None:
    p = sub.add_parser("list", help="list scenarios, adversaries, controllers, settings and "
                       "gymnasium ids",
                       description="List what rhsim knows: bundled scenarios, adversaries, "
                       "controllers, every scenario setting with its unit and default, and the "
                       "gymnasium ids.")
    p.add_argument("section", nargs="?", default="all", choices=("all", *SECTIONS),
                   help="show only this section (default: all)")
    p.set_defaults(func=cmd_list)


def cmd_list(args) -> int:
    print("\n".join(lines(args.section)))
    return 0
