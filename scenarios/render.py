"""The SDL video driver of a render (``World(render=True)``, ``rhsim run --gif``), checked
before any frame is drawn.

highway-env draws a ``render_mode="rgb_array"`` env on an offscreen pygame surface, so no
window and no display is needed. With ``SDL_VIDEODRIVER`` unset, SDL probes its drivers in
turn and its Wayland probe prints ``error: XDG_RUNTIME_DIR is invalid or not set in the
environment.`` on every render of a machine without Wayland; so an unset (or empty) driver
is set to ``offscreen``, which renders the same frames headless. ``dummy`` renders black
frames, and a driver SDL does not have (``SDL_VIDEODRIVER=bogus``) would fail deep inside
highway-env with a pygame traceback: both are a :class:`~synth.errors.ProblemError` (one
line, exit 2 in the CLI) saying what to set instead.
"""

from __future__ import annotations

import os

from synth.errors import ProblemError

#: The driver a render uses when none is set (headless, the frames highway-env draws).
HEADLESS = "offscreen"
FIX = "unset it or set SDL_VIDEODRIVER=offscreen to render headless"


def check_render_driver() -> str:
    """The SDL video driver a render will use: ``SDL_VIDEODRIVER``, set to
    :data:`HEADLESS` when unset or empty (module docstring). Raises ProblemError for
    ``dummy`` (black frames) and for a driver pygame cannot initialise."""
    driver = os.environ.get("SDL_VIDEODRIVER", "").strip()
    if not driver:
        os.environ["SDL_VIDEODRIVER"] = HEADLESS
        return HEADLESS
    if driver == "dummy":
        raise ProblemError(f"SDL_VIDEODRIVER=dummy makes highway-env render black frames; "
                           f"{FIX}")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    try:
        pygame.display.init()
    except pygame.error as exc:
        raise ProblemError(f"SDL_VIDEODRIVER={driver!r}: pygame cannot render with this video "
                           f"driver ({exc}); {FIX}") from None
    pygame.display.quit()  # highway-env initialises the display itself
    return driver


__all__ = ["HEADLESS", "check_render_driver"]
