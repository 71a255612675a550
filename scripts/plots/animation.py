"""A run's animation: the rendered road frames cropped to the cars, under a caption band per
frame (time, step, verdict, the gap and both speeds, and a legend of the cars' colours), with
the spec's gap thresholds (``gap >= d_safe``) marked on the road behind the lead; written as
MP4 when imageio-ffmpeg is installed (``rhsim[video]``), else as GIF.

highway-env renders 1280x320 px at 10 px/m (:data:`scenarios.highway.RENDER_CONFIG`) with the
road one or two lanes high: most of a frame is empty grey. :func:`crop_box` finds one box for
the whole animation from the frames themselves: the pixels of the ego and the lead (their
render colours, :data:`CAR_COLOURS`) over every frame and the lane markings, padded, both sides
multiples of 16 (as video encoders want).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from synth.errors import ProblemError

#: The render colours of the cars (:meth:`scenarios.highway.FollowEnv.render`, highway-env's
#: ``VehicleGraphics``): name -> RGB.
CAR_COLOURS = {"ego": (50, 200, 0), "lead": (100, 200, 255), "other car": (200, 0, 150),
               "crashed": (255, 100, 100)}
#: Pixels within this distance (max over the channels) of a car colour are that car's.
COLOUR_TOL = 12
#: Road pixels kept around the cars and lane markings [px]; the crop is at least this wide.
MARGIN_X, MARGIN_Y, MIN_WIDTH = 48, 12, 640
#: The gap threshold markers (one colour per threshold, in order).
_MARKER_COLOURS = [(230, 40, 40), (255, 170, 0), (255, 255, 0)]


def have_mp4() -> bool:
    """True when imageio-ffmpeg (the optional extra ``rhsim[video]``) is installed."""
    import importlib.util

    return importlib.util.find_spec("imageio_ffmpeg") is not None


class Caption(list):
    """A frame's caption: its text lines (a ``list`` of ``str``), and what is marked on the
    road: ``gap_levels``, pairs ``(metres, label)`` drawn that far behind the lead's rear, and
    ``px_per_m``, the render's scale."""

    def __init__(self, lines: Sequence[str], gap_levels: Sequence[tuple[float, str]] = (),
                 px_per_m: float = 10.0):
        super().__init__(lines)
        self.gap_levels = tuple(gap_levels)
        self.px_per_m = float(px_per_m)


def car_pixels(frame: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{car name: (rows, cols)}``: the pixels of each car of :data:`CAR_COLOURS` in
    ``frame``. The road, its markings and the cars' outlines are grey (``r == g == b``) and
    every car colour is not, so only the coloured pixels are classified."""
    rgb = np.asarray(frame)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    ys, xs = np.nonzero((r != g) | (g != b))
    px = rgb[ys, xs, :3].astype(np.int16)
    out = {}
    for name, colour in CAR_COLOURS.items():
        m = np.all(np.abs(px - np.array(colour, np.int16)) <= COLOUR_TOL, axis=1)
        out[name] = (ys[m], xs[m])
    return out


def car_mask(frame: np.ndarray, cars: Sequence[str] = tuple(CAR_COLOURS)) -> np.ndarray:
    """Boolean (H, W): the pixels of ``cars`` (names of :data:`CAR_COLOURS`) in ``frame``."""
    out = np.zeros(np.asarray(frame).shape[:2], dtype=bool)
    pixels = car_pixels(frame)
    for name in cars:
        out[pixels[name]] = True
    return out


def _lane_rows(frame: np.ndarray) -> np.ndarray:
    """The rows of the lane markings: at least a third of the row near white."""
    rgb = np.asarray(frame)
    white = (rgb[..., 0] >= 235) & (rgb[..., 1] >= 235) & (rgb[..., 2] >= 235)
    return np.flatnonzero(white.mean(axis=1) >= 1 / 3)


def crop_box(frames: Sequence[np.ndarray]) -> tuple[int, int, int, int]:
    """``(y0, y1, x0, x1)``: one crop for every frame, holding every pixel of the ego, the
    lead (and a crashed car) of every frame and the lane markings, with margins; both sides
    multiples of 16 where the frame allows. Frames without a car: the whole frame."""
    return _scan(frames)[0]


def _scan(frames: Sequence[np.ndarray]) -> tuple[tuple[int, int, int, int], list[str]]:
    """:func:`crop_box` and the names of the cars seen in any frame, in one pass. The crop
    follows the ego, the lead and a crashed car: an other car (the cut-in car before it is the
    lead, the released lead driving away) shows where it is inside but does not widen it."""
    h, w = np.asarray(frames[0]).shape[:2]
    ys, xs, seen = [], [], set()
    for f in frames:
        pixels = car_pixels(f)
        seen |= {n for n, (r, _) in pixels.items() if len(r)}
        for name in ("ego", "lead", "crashed"):
            r, c = pixels[name]
            if len(r):
                ys += [int(r.min()), int(r.max())]
                xs += [int(c.min()), int(c.max())]
        rows = _lane_rows(f)
        if len(rows):
            ys += [int(rows.min()), int(rows.max())]
    if not xs:
        return (0, h, 0, w), sorted(seen)
    y0, y1 = _span(min(ys) - MARGIN_Y, max(ys) + 1 + MARGIN_Y, h, 0)
    x0, x1 = _span(min(xs) - MARGIN_X, max(xs) + 1 + MARGIN_X, w, MIN_WIDTH)
    return (y0, y1, x0, x1), sorted(seen)


def _span(lo: int, hi: int, size: int, minimum: int) -> tuple[int, int]:
    """``[lo, hi)`` widened to ``minimum`` and to a multiple of 16 (both about its centre),
    then shifted inside ``[0, size)``; the whole axis when it does not fit."""
    n = max(hi - lo, minimum)
    n = min(-(-n // 16) * 16, size)
    mid = (lo + hi) // 2
    a = min(max(mid - n // 2, 0), size - n)
    return a, a + n


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def overlay(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """``frame`` (H, W, 3) uint8 with ``lines`` of text in a dark box at its top left."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    draw = ImageDraw.Draw(img, "RGBA")
    size = max(12, img.height // 14)
    font = _font(size)
    pad, y = size // 2, size // 2
    boxes = [draw.textbbox((0, 0), t, font=font) for t in lines]
    w = max((b[2] - b[0] for b in boxes), default=0) + 2 * pad
    h = sum(b[3] - b[1] + size // 3 for b in boxes) + 2 * pad
    draw.rectangle([pad, pad, pad + w, pad + h], fill=(0, 0, 0, 150))
    for t, b in zip(lines, boxes, strict=True):
        draw.text((2 * pad, y + pad), t, font=font, fill=(255, 255, 255, 255))
        y += b[3] - b[1] + size // 3
    return np.asarray(img)


#: The caption band's text size [px] and line height.
_TEXT, _LINE = 15, 21


def band_height(n_lines: int) -> int:
    """The caption band's height for ``n_lines`` text lines and the legend line, rounded so
    the frame stays a multiple of 16 high."""
    return -(-(8 + _LINE * (n_lines + 1) + 4) // 16) * 16


def compose(frame: np.ndarray, box: tuple[int, int, int, int], caption: Sequence[str] = (),
            legend: Sequence[str] = ("ego", "lead")) -> np.ndarray:
    """One animation frame: ``frame`` cropped to ``box`` (:func:`crop_box`) with the gap
    thresholds of a :class:`Caption` marked behind the lead, under a dark band with the
    caption lines and a legend of the ``legend`` cars' colours (and the markers)."""
    from PIL import Image, ImageDraw

    y0, y1, x0, x1 = box
    road = np.array(np.asarray(frame)[y0:y1, x0:x1, :3], dtype=np.uint8)
    levels = getattr(caption, "gap_levels", ())
    lead = car_mask(road, ("lead",))
    img = Image.fromarray(road)
    draw = ImageDraw.Draw(img)
    if levels and lead.any():  # the lead's rear, and each threshold that far behind it
        rows, cols = np.nonzero(lead)
        rear, top, bottom = int(cols.min()), int(rows.min()), int(rows.max())
        scale = getattr(caption, "px_per_m", 10.0)
        for (metres, _), col in zip(levels, _MARKER_COLOURS, strict=False):
            x = int(round(rear - metres * scale))
            if 0 <= x < road.shape[1]:
                draw.rectangle([x - 1, top - 6, x + 1, bottom + 6], fill=col)
    road = np.asarray(img)
    band_h = band_height(len(caption))
    out = Image.new("RGB", (road.shape[1], band_h + road.shape[0]), (28, 28, 28))
    out.paste(Image.fromarray(road), (0, band_h))
    draw = ImageDraw.Draw(out)
    font = _font(_TEXT)
    y = 6
    for line in caption:
        draw.text((10, y), line, font=font, fill=(255, 255, 255))
        y += _LINE
    x = 10
    entries = [(CAR_COLOURS[n], n, "box") for n in legend]
    entries += [(col, f"{label} (behind the lead)", "bar")
                for (_, label), col in zip(levels, _MARKER_COLOURS, strict=False)]
    for col, text, kind in entries:
        if kind == "box":
            draw.rectangle([x, y + 4, x + 22, y + 14], fill=col, outline=(0, 0, 0))
        else:
            draw.rectangle([x + 10, y + 1, x + 12, y + 17], fill=col)
        draw.text((x + 28, y), text, font=font, fill=(220, 220, 220))
        x += 28 + int(draw.textlength(text, font=font)) + 18
    return np.asarray(out)


def frame_captions(result) -> list[Caption]:
    """Per frame of an :class:`scenarios.episode.EpisodeResult` (one per state): the time,
    step and verdict, the gap and both speeds; the spec's constant gap thresholds of the
    guarantee (``gap >= 5`` of ``follow``, ``gap <= 14`` of ``platoon``) to mark on the road."""
    import synth
    from scripts.plots.predicates import atoms

    try:
        levels = [(float(a.threshold({"gap": np.zeros(1)})[0]), a.text)
                  for a in atoms(result.scenario.phi_text)
                  if a.role == "guarantee" and a.signal == "gap" and a.constant]
    except synth.SynthError:  # no readable spec to mark: the frames are still drawn
        levels = []
    try:
        from scenarios.highway import RENDER_CONFIG

        scale = float(RENDER_CONFIG["scaling"])
    except ImportError:
        scale = 10.0
    out = []
    n = len(result.u)
    for k in range(len(result.frames)):
        kk = min(k, len(result.states) - 1)
        verdict = result.verdicts[k] if k < n else "end"
        g, v, vl = (float(x) for x in result.states[kk][:3])
        out.append(Caption([f"t = {result.times[kk]:5.1f} s   step {k}   verdict {verdict}",
                            f"gap {g:6.2f} m   ego v {v:5.1f} m/s   lead vl {vl:5.1f} m/s"],
                           levels, scale))
    return out


def animation_frames(frames: Sequence[np.ndarray],
                     captions: Sequence[Sequence[str]] | None = None) -> list[np.ndarray]:
    """The frames as written: each cropped to the cars (one :func:`crop_box` for all) under
    its caption band (:func:`compose`); the legend names the cars present in the frames."""
    if not len(frames):
        raise ProblemError("no frames to write (run with rendering on)")
    box, seen = _scan(frames)
    present = ["ego", "lead"] + [n for n in ("other car", "crashed") if n in seen]
    caps = captions if captions is not None else [() for _ in frames]
    return [compose(f, box, c, present) for f, c in zip(frames, caps, strict=True)]


def write_animation(frames: Sequence[np.ndarray], path_stem: str | Path, fps: float = 5.0,
                    captions: Sequence[Sequence[str]] | None = None) -> Path:
    """The frames (:func:`animation_frames`: cropped, captioned) as ``PATH_STEM.mp4`` when
    imageio-ffmpeg is installed, else as ``PATH_STEM.gif``. Returns the path."""
    frames = animation_frames(frames, captions)
    stem = Path(path_stem)
    if have_mp4():
        import imageio.v2 as imageio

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
