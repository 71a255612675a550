"""Draw a :class:`synth.trees.DecisionTree` as a layered picture (matplotlib, Agg backend).

    from scripts.plots.tree import draw_tree
    draw_tree(res.tree, "tree.png", names=(["a"], ["al"]))

Nodes are boxes labelled with their inputs ``u_k``, laid out by depth (left to right) with the
leaves spread evenly; edges are labelled with the cells of ``w_k`` (``rhsim solve --game
reactive --tree-png``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from scripts.plots import pyplot
from synth.trees import DecisionTree, fmt_num


@dataclass
class TreeLayout:
    """Node positions (depth, y) by node id, the nodes (id, node, depth), the edges
    (parent id, child id, the cell of w) and the number of leaves."""

    pos: dict[int, tuple[float, float]] = field(default_factory=dict)
    nodes: list[tuple[int, DecisionTree, int]] = field(default_factory=list)
    edges: list[tuple[int, int, str]] = field(default_factory=list)
    leaves: int = 0


def tree_layout(tree: DecisionTree, w_names: Sequence[str] | None = None) -> TreeLayout:
    """Lay the tree out by depth (x) with the leaves spread evenly (y) and each parent
    centred on its children."""
    lay = TreeLayout()

    def place(node: DecisionTree, depth: int) -> float:
        me = len(lay.nodes)
        lay.nodes.append((me, node, depth))
        if not node.branches:
            y = float(lay.leaves)
            lay.leaves += 1
        else:
            ys = []
            for b in node.branches:
                cid = len(lay.nodes)
                ys.append(place(b.child, depth + 1))
                wn = w_names or (["w"] if len(b.lo) == 1 else
                                 [f"w[{i}]" for i in range(len(b.lo))])
                cell = ", ".join(f"{n}{depth} in [{fmt_num(a)}, {fmt_num(c)}]"
                                 for n, a, c in zip(wn, b.lo, b.hi, strict=True))
                lay.edges.append((me, cid, cell))
            y = sum(ys) / len(ys)
        lay.pos[me] = (float(depth), y)
        return y

    place(tree, 0)
    return lay


def draw_tree(tree: DecisionTree, path: str | Path,
              names: tuple[Sequence[str], Sequence[str]] | None = None,
              title: str | None = None) -> Path:
    """Write the drawing to ``path`` (format from the suffix); ``names`` = (input names,
    disturbance names). Returns the path."""
    plt = pyplot()
    u_names, w_names = names if names is not None else (None, None)
    lay = tree_layout(tree, w_names)
    n_leaves = max(lay.leaves, 1)
    fig, ax = plt.subplots(figsize=(3 + 2.6 * tree.depth, 1 + 0.7 * n_leaves))
    for a, b, label in lay.edges:
        (x0, y0), (x1, y1) = lay.pos[a], lay.pos[b]
        ax.plot([x0, x1], [y0, y1], color="0.5", lw=1, zorder=1)
        ax.text((x0 + x1) / 2, (y0 + y1) / 2, label, fontsize=7, ha="center", va="bottom",
                color="tab:red")
    for me, node, depth in lay.nodes:
        un = u_names or (["u"] if len(node.u) == 1 else [f"u[{i}]" for i in range(len(node.u))])
        text = "\n".join(f"{n}{depth} = {fmt_num(v)}" for n, v in zip(un, node.u, strict=True))
        x, y = lay.pos[me]
        color = "tab:blue" if len(node.branches) <= 1 else "tab:red"
        ax.text(x, y, text, fontsize=8, ha="center", va="center", zorder=2,
                bbox={"boxstyle": "round", "fc": "white", "ec": color})
    ax.set_xlim(-0.5, tree.depth - 0.5)
    ax.set_ylim(-0.7, n_leaves - 0.3)
    ax.invert_yaxis()
    ax.axis("off")
    if title:
        ax.set_title(title)
    out = Path(path)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out
