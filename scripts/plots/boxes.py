"""The paper's Sec. 3 picture: eps-cegis's candidates and removed boxes over the iterations.

    from scripts.plots.boxes import draw_boxes
    draw_boxes(problem, res, "boxes.png")

Each refuted candidate ``u`` gets an infinity-norm box of radius ``(eps + |rho(u, w*)|) / L_u``
(Alg. 3, Lemma 2) in which no input reaches robustness ``eps`` against the counterexample
``w*``; the search then proposes a candidate outside every box. With one controller
coordinate (``H * n_u = 1``) the picture is the set U over the iterations (one row per
removed box, the part of U still open shrinking), with two or more the boxes in the plane of
the first two coordinates of the flattened sequence ``u_0[0], u_0[1], ...`` (a projection
when there are more; the title says so), numbered and coloured by iteration. The winning
controller, if any, is the star.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scripts.plots import pyplot


@dataclass
class BoxesPicture:
    """What the picture shows, in floats: the set U per coordinate, the removed boxes
    (centre, radius) in iteration order, the winning controller (flattened) or None."""

    names: list[str]
    lo: list[float]
    hi: list[float]
    boxes: list[tuple[list[float], float]]
    winner: list[float] | None


def boxes_picture(problem, res) -> BoxesPicture:
    """The data of the picture of ``res.boxes_exact`` (an eps-cegis result for ``problem``)."""
    sets = problem.flat_sets("u")
    H, inputs = problem.horizon, problem.system.inputs
    winner = None if res.controls_exact is None else \
        [float(c) for row in res.controls_exact for c in row]
    return BoxesPicture(
        names=[f"{n}[{t}]" for t in range(H) for n in inputs],
        lo=[float(s.lo) for s in sets], hi=[float(s.hi) for s in sets],
        boxes=[([float(x) for x in c], float(r)) for c, r, _w in res.boxes_exact],
        winner=winner)


def draw_boxes(problem, res, path: str | Path, title: str | None = None) -> Path:
    """Write the picture of ``res.boxes_exact`` (an eps-cegis result for ``problem``) to
    ``path``; returns the path."""
    plt = pyplot()
    path = Path(path)
    pic = boxes_picture(problem, res)
    cmap = plt.get_cmap("viridis")
    color = [cmap(i / max(1, len(pic.boxes) - 1)) for i in range(len(pic.boxes))]
    head = title or f"{problem.source or 'problem'}: {res.verdict}"
    sub = (f"eps-cegis, eps = {res.eps:g}, {len(pic.boxes)} removed box(es), "
           f"{res.oracle_calls} oracle calls")
    if len(pic.lo) == 1:
        fig, ax = _draw_line(plt, pic, color)
    else:
        fig, ax = _draw_plane(plt, pic, color)
        if len(pic.lo) > 2:
            sub += f"; projection onto 2 of {len(pic.lo)} coordinates"
    ax.set_title(f"{head}\n{sub}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _draw_line(plt, pic: BoxesPicture, color):
    """One coordinate: row i is U with the boxes removed up to iteration i."""
    lo, hi, boxes = pic.lo[0], pic.hi[0], pic.boxes
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.35 * max(len(boxes), 1)))
    for i in range(len(boxes)):
        ax.barh(i, hi - lo, left=lo, height=0.6, color="#e8e8e8")
        for j, (c, r) in enumerate(boxes[:i + 1]):
            a, b = max(lo, c[0] - r), min(hi, c[0] + r)
            ax.barh(i, b - a, left=a, height=0.6, color=color[j], alpha=0.8)
        ax.plot([boxes[i][0][0]], [i], "k.", ms=6)
    if pic.winner is not None:
        ax.plot([pic.winner[0]], [len(boxes)], "*", color="#d62728", ms=14, label="controller")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(lo, hi)
    ax.set_ylim(-0.8, len(boxes) + 0.8)
    ax.invert_yaxis()
    ax.set_xlabel(pic.names[0])
    ax.set_ylabel("after iteration")
    return fig, ax


def _draw_plane(plt, pic: BoxesPicture, color):
    """Two or more coordinates: the boxes in the plane of the first two, numbered."""
    from matplotlib.patches import Rectangle

    lo, hi = pic.lo, pic.hi
    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False,
                           lw=1.5, ec="k", label="U"))
    for i, (c, r) in enumerate(pic.boxes):
        x, y = c[0], c[1]
        ax.add_patch(Rectangle((x - r, y - r), 2 * r, 2 * r, color=color[i], alpha=0.35,
                               lw=0))
        ax.plot([x], [y], ".", color="k", ms=5)
        if len(pic.boxes) <= 40:
            ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
    if pic.winner is not None:
        ax.plot([pic.winner[0]], [pic.winner[1]], "*", color="#d62728", ms=16,
                label="controller")
    pad = [0.05 * (h - lw) or 0.5 for lw, h in zip(lo[:2], hi[:2], strict=True)]
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(pic.names[0])
    ax.set_ylabel(pic.names[1])
    ax.legend(loc="upper right", fontsize=8)
    return fig, ax
