"""Draw the paper's game transition system D (Sec. 4) for a small horizon (matplotlib, Agg).

    from scripts.plots.games import draw_games
    draw_games(3, "D.png")

Nodes are the order-preserving quantifier orders ``Q`` (``C(2H, H)`` of them), in columns by
the number of revealed stages (:func:`synth.games.revealed`: environment moves before the last
decision ``∃u_{H-1}``); the nodes of D reachable from ``a_0`` are boxes labelled with their
decision variable, the other orders small grey labels. Edges are D's rules (UpdateDom,
UpdateReact, PathToCont, PathToBot), each named on the edge (``T``/``F``: the label ⟦q⟧); a
sink edge points to a small ℂ or ⊥ next to its node. The most revealed column (``a_0``) is on
the left. The dominant game and the fully reactive game are marked.
"""

from __future__ import annotations

from pathlib import Path

from scripts.plots import pyplot
from synth.games import (
    CAUSAL,
    Game,
    dominant,
    fully_reactive,
    initial_game,
    is_causal,
    order_preserving,
    revealed,
    transitions,
)

RULE_COLORS = {"UpdateDom": "tab:blue", "UpdateReact": "tab:orange",
               "PathToCont": "tab:green", "PathToBot": "tab:red"}


def _layout(H: int, reach: dict) -> dict:
    """Position of every order-preserving game and of the two sinks: columns by revealed
    stages (most revealed, where ``a_0`` is, on the left), the nodes of D on top of each
    column, the other orders below them; the sinks on the right."""
    cols: dict[int, list[Game]] = {}
    for g in order_preserving(H):
        cols.setdefault(revealed(g), []).append(g)
    pos: dict = {}
    for c, games in cols.items():
        order = {g: i for i, g in enumerate(reach)}  # D's nodes in breadth-first order
        games.sort(key=lambda g: (order.get(g, len(order)), str(g)))
        nd = sum(1 for g in games if g in reach)
        for i, g in enumerate(games):
            # D's nodes 2 apart (room for the boxes and their sinks), the grey orders below
            y = -2.0 * i if i < nd else -2.0 * max(nd - 1, 0) - 1.2 - 0.45 * (i - nd)
            pos[g] = (float(H - c), y)
    return pos


def _node(node):
    """The position key of a node of D: its game, or its sink."""
    return node.sink if node.sink else node.game


def _label(t) -> str:
    return f"{t.rule} ({'T' if t.label else 'F'})"


def draw_games(H: int, path: str | Path, title: str | None = None) -> Path:
    """Write the drawing of D for horizon ``H`` to ``path`` (format from the suffix)."""
    plt = pyplot()
    trans = transitions(H)
    reach = {t.src.game: t.src.k for t in trans}
    pos = _layout(H, reach)
    # the unreached orders are drawn for H <= 3 only (beyond, a count per column)
    ys = [y for g, (_x, y) in pos.items() if H <= 3 or g in reach]
    if H > 3:
        ys.append(min(ys) - 1.6)
    span = max(ys) - min(ys) if len(ys) > 1 else 1.0
    fig, ax = plt.subplots(figsize=(3.6 * (H + 2) + 1, 2.0 + 0.45 * max(span, 3.0)))
    arcs = _draw_edges(ax, trans, pos)
    _draw_nodes(ax, H, pos, reach)
    if H > 3:
        _draw_unreached_counts(ax, H, pos, reach)
    _style(plt, ax, H, pos, reach, ys, span, title)
    fig.tight_layout()
    _label_arcs(ax, arcs)  # after the layout: the labels sit in display coordinates
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _draw_edges(ax, trans, pos: dict) -> list:
    """The edges between games (under the boxes), and each sink edge to a small copy of its
    sink next to its node (ℂ above right, ⊥ below right), so no edge crosses the plot.
    Returns the arcs between games, to be labelled once the layout is final."""
    arcs = []
    for t in trans:
        x0, y0 = pos[_node(t.src)]
        col = RULE_COLORS[t.rule]
        if t.dst.sink:
            up = t.dst.sink == CAUSAL
            x1, y1 = x0 + 0.32, y0 + (0.72 if up else -0.72)
            ax.annotate("", xy=(x1, y1), xytext=(x0 + 0.12, y0 + (0.2 if up else -0.2)),
                        arrowprops=dict(arrowstyle="-|>", color=col, lw=1.3, shrinkB=9),
                        zorder=1)
            ax.text(x1, y1, t.dst.sink, fontsize=11, ha="center", va="center", zorder=4,
                    color=col, bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec=col))
            ax.text(x1 + 0.07, y1, _label(t), fontsize=7.5, color=col, ha="left",
                    va="center", zorder=3)
            continue
        x1, y1 = pos[_node(t.dst)]
        # long arcs bend less (they would leave the axes)
        rad = {"UpdateDom": 0.15, "UpdateReact": 0.3}[t.rule] / max(1.0, abs(x1 - x0)) ** 0.5
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0),
                    arrowprops=dict(arrowstyle="-|>", color=col, lw=1.5, shrinkA=16, shrinkB=16,
                                    connectionstyle=f"arc3,rad={rad}"), zorder=1)
        arcs.append(((x0, y0), (x1, y1), rad, _label(t), col))
    return arcs


def _tags(H: int, g: Game) -> list[str]:
    """What a node of D is: a0, the dominant game, the fully reactive one; causal or not."""
    tags = [name for name, special in (("a0", initial_game(H)), ("dominant", dominant(H)),
                                       ("fully reactive", fully_reactive(H))) if g == special]
    return [*tags, "causal" if is_causal(g) else "non-causal"]


def _draw_nodes(ax, H: int, pos: dict, reach: dict) -> None:
    """The nodes of D as boxes (the dominant and the fully reactive game outlined); the
    unreached orders as small grey labels for H <= 3 (beyond, they are counted)."""
    dom, full = dominant(H), fully_reactive(H)
    small = 6 if H <= 3 else 4
    for g, (x, y) in pos.items():
        if not isinstance(g, Game):
            continue
        if g not in reach:
            if H <= 3:
                ax.text(x, y, str(g), fontsize=small, color="0.6", ha="center", va="center",
                        zorder=2)
            continue
        ec = ("tab:purple" if g == dom else "tab:green" if g == full else "black")
        lw = 2.6 if g in (dom, full) else 1.0
        ax.text(x, y, f"(∃u{reach[g]}, {g})\n" + ", ".join(_tags(H, g)), fontsize=8.5,
                ha="center", va="center", zorder=4,
                bbox=dict(boxstyle="round,pad=0.35",
                          fc="#eef5ff" if is_causal(g) else "#f4f4f4", ec=ec, lw=lw))


def _draw_unreached_counts(ax, H: int, pos: dict, reach: dict) -> None:
    for c in range(H + 1):
        n = sum(1 for g, (x, _y) in pos.items() if x == H - c and g not in reach)
        if n:
            y = min(yy for g, (x, yy) in pos.items() if x == H - c and g in reach)
            ax.text(H - c, y - 1.2, f"+ {n} order-preserving games\nnot reached from a0",
                    fontsize=8, color="0.5", ha="center", va="center")


def _style(plt, ax, H: int, pos: dict, reach: dict, ys: list, span: float, title) -> None:
    """Limits, the revealed-stages axis, the rules' legend and the title."""
    xs = [p[0] for p in pos.values()]
    ax.set_xlim(min(xs) - 0.6, max(xs) + 0.9)
    ax.set_ylim(min(ys) - 0.08 * span - 0.6, max(ys) + 0.15 * span + 1.8)
    ax.set_xticks(range(H + 1), [f"{H - c} revealed" for c in range(H + 1)], fontsize=9)
    ax.tick_params(axis="x", length=0)
    ax.set_yticks([])
    for side in ("left", "right", "top"):
        ax.spines[side].set_visible(False)
    ax.set_xlabel(f"number of revealed stages (environment moves before ∃u{H - 1})",
                  fontsize=9)
    handles = [plt.Line2D([], [], color=c, lw=2, label=r) for r, c in RULE_COLORS.items()]
    handles.append(plt.Line2D([], [], color="none", label="(T)/(F): the label ⟦q⟧"))
    ax.legend(handles=handles, loc="lower right", fontsize=8, frameon=False)
    ax.set_title(title or f"The game transition system D for H = {H}: {len(reach)} nodes of D "
                 f"(boxes) among the {sum(1 for g in pos if isinstance(g, Game))} "
                 "order-preserving games", fontsize=11)


def _label_arcs(ax, arcs: list) -> None:
    """Each arc's label on the arc's midpoint: arc3 bends in display space, its quadratic
    Bezier's midpoint is the chord's midpoint + rad / 2 * (dy, -dx) (display coordinates)."""
    to_disp, to_data = ax.transData.transform, ax.transData.inverted().transform
    for a, b, rad, lab, col in arcs:
        (ax_, ay), (bx, by) = to_disp(a), to_disp(b)
        mid = ((ax_ + bx) / 2 + rad / 2 * (by - ay), (ay + by) / 2 - rad / 2 * (bx - ax_))
        mx, my = to_data(mid)
        ax.text(mx, my, lab, fontsize=7.5, color=col, ha="center", va="center", zorder=3,
                bbox=dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.9))


__all__ = ["draw_games"]
