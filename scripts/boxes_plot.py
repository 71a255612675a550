"""The paper's Sec. 3 picture: eps-cegis's candidates and removed boxes over the iterations.

    from scripts.boxes_plot import draw_boxes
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

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402


def _coordinate_names(problem) -> list[str]:
    H, names = problem.horizon, problem.system.inputs
    return [f"{n}[{t}]" for t in range(H) for n in names]


def draw_boxes(problem, res, path: str | Path, title: str | None = None) -> Path:
    """Write the picture of ``res.boxes_exact`` (an eps-cegis result for ``problem``) to
    ``path``; returns the path."""
    path = Path(path)
    sets = problem.flat_sets("u")
    names = _coordinate_names(problem)
    boxes = list(res.boxes_exact)
    cmap = plt.get_cmap("viridis")
    color = [cmap(i / max(1, len(boxes) - 1)) for i in range(len(boxes))]
    winner = None if res.controls_exact is None else \
        [float(c) for row in res.controls_exact for c in row]
    lo = [float(s.lo) for s in sets]
    hi = [float(s.hi) for s in sets]
    head = title or f"{problem.source or 'problem'}: {res.verdict}"
    sub = (f"eps-cegis, eps = {res.eps:g}, {len(boxes)} removed box(es), "
           f"{res.oracle_calls} oracle calls")
    if len(sets) == 1:
        fig, ax = plt.subplots(figsize=(8, 1.2 + 0.35 * max(len(boxes), 1)))
        for i in range(len(boxes)):  # row i: U with the boxes removed up to iteration i
            ax.barh(i, hi[0] - lo[0], left=lo[0], height=0.6, color="#e8e8e8")
            for j, (c, r, _w) in enumerate(boxes[:i + 1]):
                c, r = float(c[0]), float(r)
                a, b = max(lo[0], c - r), min(hi[0], c + r)
                ax.barh(i, b - a, left=a, height=0.6, color=color[j], alpha=0.8)
            ax.plot([float(boxes[i][0][0])], [i], "k.", ms=6)
        if winner is not None:
            ax.plot([winner[0]], [len(boxes)], "*", color="#d62728", ms=14, label="controller")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(-0.8, len(boxes) + 0.8)
        ax.invert_yaxis()
        ax.set_xlabel(names[0])
        ax.set_ylabel("after iteration")
    else:
        fig, ax = plt.subplots(figsize=(6.5, 6))
        ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False,
                               lw=1.5, ec="k", label="U"))
        for i, (c, r, _w) in enumerate(boxes):
            x, y, r = float(c[0]), float(c[1]), float(r)
            ax.add_patch(Rectangle((x - r, y - r), 2 * r, 2 * r, color=color[i], alpha=0.35,
                                   lw=0))
            ax.plot([x], [y], ".", color="k", ms=5)
            if len(boxes) <= 40:
                ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        if winner is not None:
            ax.plot([winner[0]], [winner[1]], "*", color="#d62728", ms=16, label="controller")
        pad = [0.05 * (h - lw) or 0.5 for lw, h in zip(lo[:2], hi[:2], strict=True)]
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.legend(loc="upper right", fontsize=8)
        if len(sets) > 2:
            sub += f"; projection onto 2 of {len(sets)} coordinates"
    ax.set_title(f"{head}\n{sub}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
