"""``rhsim games``: the paper's game transition system D (Sec. 4) for a small horizon, drawn
(``--png``) or listed (``--text``): the order-preserving quantifier orders, the nodes of D
reachable from ``a_0`` and its edges, each named by the rule that produces it."""

from __future__ import annotations

from synth.errors import InputError

MAX_HORIZON = 5


def register(sub) -> None:
    p = sub.add_parser("games", help="draw or list the game transition system D for a small H",
                       description="The paper's transition system D over quantifier orders "
                       "(Sec. 4): nodes are the order-preserving games, edges D's rules "
                       "(UpdateDom, UpdateReact, PathToCont, PathToBot); the dominant and the "
                       "fully reactive game are marked.")
    p.add_argument("--horizon", type=int, default=3, help=f"H, 1..{MAX_HORIZON} (default 3)")
    p.add_argument("--png", metavar="PNG", default=None, help="draw D into PNG")
    p.add_argument("--text", action="store_true",
                   help="print the graph as lines (the default when --png is not given)")
    p.set_defaults(func=cmd_games)


def check_horizon(H) -> int:
    if not isinstance(H, int) or isinstance(H, bool) or not 1 <= H <= MAX_HORIZON:
        raise InputError(f"--horizon: expected an integer in 1..{MAX_HORIZON} (D has "
                         f"C(2H, H) games), got {H!r}")
    return H


def lines(H: int) -> list[str]:
    """The graph as lines: a header, one ``node`` line per order-preserving game, one ``edge``
    line per edge of D reachable from ``a_0``."""
    from synth.games import (
        dominant,
        fully_reactive,
        initial_game,
        is_causal,
        order_preserving,
        revealed,
        transitions,
    )

    trans = transitions(H)
    reach = {t.src.game: t.src.k for t in trans}
    games = list(order_preserving(H))
    out = [f"D for H = {H}: {len(games)} order-preserving games, {len(reach)} of them nodes of "
           f"D reachable from a0, {len(trans)} edges"]
    for g in sorted(games, key=lambda g: (revealed(g), str(g))):
        tags = [f"revealed={revealed(g)}", "causal" if is_causal(g) else "non-causal"]
        if g in reach:
            tags.append(f"D-node (∃u{reach[g]})")
        for name, special in (("a0", initial_game(H)), ("dominant", dominant(H)),
                              ("fully-reactive", fully_reactive(H))):
            if g == special:
                tags.append(name)
        out.append(f"node  {g}  [{', '.join(tags)}]")
    for t in trans:
        out.append(f"edge  {t.src} --{t.rule}--> {t.dst}  (⟦q⟧ = {str(t.label).lower()})")
    return out


def cmd_games(args) -> int:
    from scripts import checks

    H = check_horizon(args.horizon)
    png = checks.output_file(args.png, "--png", "D.png") if args.png is not None else None
    if args.text or png is None:
        print("\n".join(lines(H)))
    if png is not None:
        from scripts.plots.games import draw_games

        draw_games(H, png)
        print(f"wrote {png}")
    return 0
