"""A run's animation: the rendered road frames with a caption per frame (time, gap, speed,
verdict), written as MP4 when imageio-ffmpeg is installed (``rhsim[video]``), else as GIF."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from synth.errors import ProblemError


def have_mp4() -> bool:
    """True when imageio-ffmpeg (the optional extra ``rhsim[video]``) is installed."""
    import importlib.util

    return importlib.util.find_spec("imageio_ffmpeg") is not None


def overlay(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """``frame`` (H, W, 3) uint8 with ``lines`` of text in a dark box at its top left."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    draw = ImageDraw.Draw(img, "RGBA")
    size = max(12, img.height // 14)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    pad, y = size // 2, size // 2
    boxes = [draw.textbbox((0, 0), t, font=font) for t in lines]
    w = max((b[2] - b[0] for b in boxes), default=0) + 2 * pad
    h = sum(b[3] - b[1] + size // 3 for b in boxes) + 2 * pad
    draw.rectangle([pad, pad, pad + w, pad + h], fill=(0, 0, 0, 150))
    for t, b in zip(lines, boxes, strict=True):
        draw.text((2 * pad, y + pad), t, font=font, fill=(255, 255, 255, 255))
        y += b[3] - b[1] + size // 3
    return np.asarray(img)


def frame_captions(result) -> list[list[str]]:
    """Per frame of an :class:`scenarios.episode.EpisodeResult` (one per state): the time,
    the gap and the step's verdict."""
    out = []
    n = len(result.u)
    for k in range(len(result.frames)):
        kk = min(k, len(result.states) - 1)
        verdict = result.verdicts[k] if k < n else "end"
        g = float(result.states[kk][0])
        out.append([f"t = {result.times[kk]:5.1f} s   step {k}",
                    f"gap {g:6.2f} m   v {result.states[kk][1]:5.1f} m/s",
                    f"verdict {verdict}"])
    return out


def write_animation(frames: Sequence[np.ndarray], path_stem: str | Path, fps: float = 5.0,
                    captions: Sequence[Sequence[str]] | None = None) -> Path:
    """The frames as ``PATH_STEM.mp4`` when imageio-ffmpeg is installed, else as
    ``PATH_STEM.gif``, each frame with its caption lines drawn over it. Returns the path."""
    if captions is not None:
        frames = [overlay(f, c) for f, c in zip(frames, captions, strict=True)]
    stem = Path(path_stem)
    if have_mp4():
        import imageio.v2 as imageio

        if not len(frames):
            raise ProblemError("no frames to write (run with rendering on)")
        path = stem.with_suffix(".mp4")
        path.parent.mkdir(parents=True, exist_ok=True)
        with imageio.get_writer(path, fps=float(fps), codec="libx264", quality=7,
                                macro_block_size=16, ffmpeg_log_level="error") as w:
            for f in frames:
                w.append_data(np.asarray(f, dtype=np.uint8))
        return path
    return write_gif(frames, stem.with_suffix(".gif"), fps=fps)


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 5.0) -> Path:
    """Write rgb frames (each (height, width, 3) uint8) as a looping GIF at ``fps``."""
    import imageio.v2 as imageio

    if not len(frames):
        raise ProblemError("no frames to write (run with rendering on)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames],
                    duration=1000.0 / float(fps), loop=0)
    return path
