"""Checks of command-line values, made before any work starts.

Each raises a :class:`synth.errors.InputError` (a ``ValueError``) whose message starts with the
flag at fault; ``rhsim`` prints it on one line and exits 2. A leaf module: the CLI
(:mod:`scripts.cli`) and the sweep (:mod:`scripts.sweep`) both import it, it imports neither.
"""

from __future__ import annotations

import os
from pathlib import Path

from synth.errors import InputError


class UsageError(InputError):
    """Bad command-line input: printed as one line on stderr, exit status 2."""


#: Seeds are passed to numpy and gymnasium, which take non-negative integers; 2**32 - 1 is
#: the largest seed every one of them accepts the same way.
MAX_SEED = 2**32 - 1


def seed(value: int, flag: str = "--seed") -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_SEED:
        raise InputError(f"{flag}: a seed must be an integer in 0..{MAX_SEED}, got {value!r}")
    return value


def figure_formats() -> dict[str, str]:
    """The file extensions matplotlib can write (``png``, ``pdf``, ``svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return FigureCanvasBase.get_supported_filetypes()


def _writable_parent(p: Path, flag: str) -> None:
    anc = p.parent if str(p.parent) else Path(".")
    if not anc.exists():  # refused now: the figure is drawn after the work
        raise InputError(f"{flag}: cannot write {p}: the directory {anc} does not exist")
    if not anc.is_dir():
        raise InputError(f"{flag}: cannot write {p}: {anc} is not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: cannot write {p}: {anc} is not writable")


def output_file(value: str | None, flag: str, default_name: str | None = None) -> Path | None:
    """A figure file to write: a name whose extension matplotlib can write, in a writable
    place. An existing directory gets ``default_name`` inside it when one is given."""
    if value is None:
        return None
    if not str(value).strip():
        raise InputError(f"{flag}: expected a file name, got an empty string")
    p = Path(value)
    if p.is_dir():
        if default_name is None:
            raise InputError(f"{flag}: {p} is a directory, expected a file name such as "
                             f"{p / 'figure.png'}")
        p = p / default_name
    ext = p.suffix.lower().lstrip(".")
    formats = figure_formats()
    if ext not in formats:
        got = f"extension {p.suffix!r}" if ext else "no extension"
        raise InputError(f"{flag}: {p} has {got}; expected one of "
                         f"{', '.join('.' + e for e in sorted(formats))}")
    _writable_parent(p, flag)
    return p


def output_dir(value: str | Path, flag: str = "--out") -> Path:
    """An output directory, created now (so a bad one is reported before the work)."""
    if not str(value).strip():
        raise InputError(f"{flag}: expected a directory, got an empty string")
    p = Path(value)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag}: {p} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{flag}: cannot create the directory {p}: "
                         f"{exc.strerror or exc}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: the directory {p} is not writable")
    return p


def next_free_dir(base: str | Path) -> Path:
    """``base`` if it does not exist or is an empty directory, else the first free
    ``base-1``, ``base-2``, ... (a fresh folder per run: nothing is overwritten)."""
    base = Path(base)
    candidate, i = base, 0
    while candidate.exists() and (not candidate.is_dir() or any(candidate.iterdir())):
        i += 1
        candidate = base.with_name(f"{base.name}-{i}")
    return candidate


def fresh_output_dir(value: str | Path, flag: str = "--out", *, force: bool = False,
                     clear: tuple[str, ...] = ()) -> Path:
    """An output directory chosen by the user: an existing non-empty one is refused unless
    ``force`` (then the files named in ``clear`` are removed first, so no stale file of an
    earlier run is left beside the new ones)."""
    if not str(value).strip():
        raise InputError(f"{flag}: expected a directory, got an empty string")
    p = Path(value)
    if p.is_dir() and any(p.iterdir()):
        if not force:
            raise InputError(f"{flag}: {p} exists and is not empty; choose another directory, "
                             "leave out --out for a fresh one, or add --force to replace its "
                             "run files")
        for name in clear:
            f = p / name
            if f.is_file():
                f.unlink()
    return output_dir(p, flag)


def check_user_code(scenario, controller: str, adversary: str, timeout: float | None = None
                    ) -> None:
    """Load a user controller or adversary now, so a bad reference costs no episode (each call
    into it guarded by ``timeout`` seconds, default ``scenarios.controllers.USER_TIMEOUT_S``)."""
    from scenarios.controllers import (
        USER_TIMEOUT_S,
        is_user_ref,
        make_user_adversary,
        make_user_controller,
    )

    timeout = USER_TIMEOUT_S if timeout is None else timeout
    if is_user_ref(controller):
        make_user_controller(controller, scenario, timeout)
    if is_user_ref(adversary):
        make_user_adversary(adversary, scenario, 0, timeout)
