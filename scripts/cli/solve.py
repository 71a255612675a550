"""``rhsim solve PROBLEM.toml``: synthesize a controller for a problem file and print it
(:func:`synth.solve`; ``--json`` one JSON object; ``--tree-png``/``--boxes-png`` figures)."""

from __future__ import annotations

import json
import sys
import time
from fractions import Fraction

import synth
from scripts.checks import UsageError
from synth.clock import guard as clock_guard


def register(sub) -> None:
    p = sub.add_parser("solve", help="synthesize a controller for a problem file (TOML)",
                       description="Synthesize a controller for a finite-horizon game "
                       "described by a TOML problem file.")
    p.add_argument("problem", help="problem file (see scenarios/games/*.toml)")
    p.add_argument("--method", default=None, choices=synth.METHODS,
                   help="synthesizer (default: the file's [synth] method, else eps-cegis)")
    p.add_argument("--game", default=None, choices=synth.GAMES + ("reactive", "affine"),
                   help="game (default: the file's [synth] game, else dominant); 'affine': an "
                   "affine causal strategy u_k = v_k + K_k w_<k (synth.solvers.affine)")
    p.add_argument("--eps", type=float, default=None, help="robustness margin (> 0)")
    p.add_argument("--timeout", type=float, default=None,
                   help="wall-clock budget [s] for the whole command, reading the file "
                   "included (default: the file's [synth] timeout, else none); out of time: "
                   "verdict unknown")
    p.add_argument("--reactivity", type=int, default=None, metavar="K",
                   help="with --game reactive: at most K revealed stages, 0 (open loop, the "
                   "dominant game) .. H-1 (fully causal, the default)")
    p.add_argument("--depth", type=int, default=None, metavar="D",
                   help="with --game affine: a tree of affine nodes of D bisection levels "
                   "(0, the default: one affine law per step; at most "
                   f"{synth.solvers.affine.MAX_DEPTH})")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--tree-png", metavar="PNG", default=None,
                   help="with --game reactive: draw the decision tree into PNG")
    p.add_argument("--boxes-png", metavar="PNG", default=None,
                   help="with eps-cegis (game dominant): draw the candidates and removed boxes "
                   "over the iterations into PNG (the paper's Sec. 3 figure)")
    p.set_defaults(func=cmd_solve)


def cmd_solve(args) -> int:
    t0 = time.perf_counter()  # --timeout counts from here: reading the file is in the budget
    _check_flags(args)  # the flags first (cheap, and a mistake there needs no file)
    problem = synth.Problem.from_toml(args.problem)
    opts = problem.options  # [synth] method, game, timeout: checked by from_toml
    timeout = args.timeout if args.timeout is not None else opts.get("timeout")
    with clock_guard(None if timeout is None else t0 + timeout, timeout):
        return _solve(args, problem, opts, timeout)


def _solve(args, problem: synth.Problem, opts: dict, timeout) -> int:
    game = args.game or opts.get("game", "dominant")
    method = args.method or opts.get("method")
    if game == "affine":
        return _solve_affine(args, problem, method, timeout)
    kw = _game_options(args, problem, game, method)
    tree_png, boxes_png = _figure_files(args, game, kw)
    res = synth.solve(problem, game=game, eps=args.eps, timeout_s=timeout, **kw)
    _draw_figures(problem, res, tree_png, boxes_png)
    if args.json:
        return _print_json(res)
    print(format_result(problem, res))
    return 0


def _check_flags(args) -> None:
    """The flags' own ranges, before the problem file is read."""
    from synth.validate import check_eps, check_timeout

    if args.eps is not None:
        check_eps(args.eps, key="--eps", err=synth.InputError)
    check_timeout(args.timeout, key="--timeout")
    if args.depth is not None and not 0 <= args.depth <= synth.solvers.affine.MAX_DEPTH:
        raise UsageError(f"--depth: expected an integer in 0..{synth.solvers.affine.MAX_DEPTH} "
                         f"(bisection levels of the tree of affine nodes), got {args.depth}")
    if args.reactivity is not None and args.reactivity < 0:
        raise UsageError(f"--reactivity: expected an integer in 0..H-1 (revealed stages), got "
                         f"{args.reactivity}")


def _game_options(args, problem: synth.Problem, game: str, method) -> dict:
    """``synth.solve``'s keyword arguments for a game other than affine: the method of an
    open-loop game, the reactivity of the reactive one (each flag only where it applies)."""
    if args.depth is not None:
        raise UsageError(f"--depth: only game 'affine' builds trees of affine nodes (this is "
                         f"game {game!r}); add --game affine")
    if game != synth.GameKind.REACTIVE:
        if args.reactivity is not None:
            raise UsageError(f"--reactivity: only game 'reactive' reveals stages (this is game "
                             f"{game!r}); add --game reactive")
        return {"method": method or synth.Method.EPS_CEGIS}
    if method is not None:
        given = "--method" if args.method is not None else "[synth] method"
        raise UsageError(f"{given}: game 'reactive' builds decision trees with its own "
                         f"oracles; --method applies to games {', '.join(synth.GAMES)}")
    if args.reactivity is None:
        return {}
    H = problem.horizon
    if args.reactivity > H - 1:
        raise UsageError(f"--reactivity: expected an integer in 0..{H - 1} (H - 1 = "
                         f"fully causal for horizon {H}), got {args.reactivity}")
    return {"options": synth.ReactiveOptions(reactivity=args.reactivity)}


def _figure_files(args, game: str, kw: dict):
    """The checked ``--tree-png`` and ``--boxes-png`` paths (None when not asked for)."""
    from scripts import checks

    tree_png = None
    if args.tree_png is not None:
        if game != "reactive":
            raise UsageError(f"--tree-png: only game 'reactive' builds a decision tree (this is "
                             f"game {game!r}); add --game reactive")
        tree_png = checks.output_file(args.tree_png, "--tree-png", "tree.png")
    boxes_png = None
    if args.boxes_png is not None:
        if game != synth.GameKind.DOMINANT or kw.get("method") != synth.Method.EPS_CEGIS:
            raise UsageError(f"--boxes-png: only eps-cegis on game 'dominant' removes boxes "
                             f"(this is game {game!r}, method {kw.get('method')!r})")
        boxes_png = checks.output_file(args.boxes_png, "--boxes-png", "boxes.png")
    return tree_png, boxes_png


def _draw_figures(problem: synth.Problem, res: synth.SynthResult, tree_png, boxes_png) -> None:
    if boxes_png is not None:
        from scripts.plots.boxes import draw_boxes

        draw_boxes(problem, res, boxes_png)
    if tree_png is None:
        return
    if res.tree is None:
        print(f"rhsim solve: no decision tree to draw (verdict {res.verdict}): "
              f"{tree_png} not written", file=sys.stderr)
        return
    from scripts.plots.tree import draw_tree

    sysm = problem.system
    draw_tree(res.tree, tree_png, names=(sysm.inputs, sysm.disturbances),
              title=f"{problem.source}: {res.verdict}")


def _print_json(res: synth.SynthResult) -> int:
    """``--json``: the result as strict JSON (allow_nan=False: to_json maps infinities to null
    and a string; a stray non-finite number is a bug, reported as such, not printed)."""
    try:
        text = json.dumps(res.to_json(), allow_nan=False)
    except ValueError as exc:
        raise synth.InternalError(f"result is not valid JSON: {exc}") from None
    print(text)
    return 0


def _solve_affine(args, problem: synth.Problem, method, timeout) -> int:
    """``--game affine [--depth D]``: ``synth.solve(game="affine")`` (:mod:`synth.solvers.affine`),
    printed like the other games (``--json``: the tree of affine nodes with ``gain``)."""
    for flag, given in (("--method", method), ("--tree-png", args.tree_png),
                        ("--boxes-png", args.boxes_png), ("--reactivity", args.reactivity)):
        if given is not None:
            raise UsageError(f"{flag}: does not apply to game 'affine' (a tree of affine nodes "
                             f"has its own CEGIS in its parameters)")
    depth = 0 if args.depth is None else args.depth
    res = synth.solve(problem, game="affine", eps=args.eps, timeout_s=timeout,
                      options=synth.AffineOptions(depth=depth))
    if args.json:
        return _print_json(res)
    src = problem.source or "problem"
    what = "affine causal strategy" if depth == 0 else f"tree of affine nodes, depth {depth}"
    lines = [f"{src}: {res.verdict}  ({what}, {eps_text(res.eps)})"]
    if res.tree is not None:
        lines.append(f"  u_k = v + gain . (w_0 .. w_{{k-1}}) per node ({res.tree.size} nodes), "
                     "verified exactly (synth.exact.verify_affine_tree):")
        sysm = problem.system
        lines.extend("    " + ln for ln in res.tree.render(sysm.inputs, sysm.disturbances)
                     .splitlines())
    if res.reason:
        lines.append(f"  {res.reason}")
    lines.append(f"  iterations {res.iterations}, oracle calls {res.oracle_calls} "
                 f"(bound {_num(res.oracle_call_bound)}), {seconds(res.seconds)}")
    print("\n".join(lines))
    return 0


def format_result(problem: synth.Problem, res: synth.SynthResult) -> str:
    """A readable summary of a synthesis result."""
    src = problem.source or "problem"
    who = "system" if res.game != "env-dominant" else "environment"
    lines = [f"{src}: {res.verdict}  ({res.method}, game {res.game}, {eps_text(res.eps)})"]
    if res.verdict == synth.Verdict.DOMINANT:
        names = problem.system.inputs if res.game != "env-dominant" else \
            problem.system.disturbances
        rows = res.controls_exact if res.controls_exact is not None else res.controls
        lines.append(f"  a dominant {who} strategy, verified exactly by Z3 (exact values):")
        for t, row in enumerate(rows):
            vals = ", ".join(f"{n}={_exact(v)}" for n, v in zip(names, row, strict=True))
            lines.append(f"    t={t}: {vals}")
        if res.float_certified is False:
            lines.append("  the float controls (the exact values rounded) are NOT certified: "
                         "they fail the exact check; use the exact values")
        elif res.float_certified is None and res.controls_exact is not None:
            lines.append("  the float controls (the exact values rounded) were not checked")
        if res.robustness is not None:
            lines.append(f"  worst-case robustness: {res.robustness:.6g}")
    elif res.verdict == synth.Verdict.REACTIVE and res.tree is not None:
        lines.append(f"  a causal decision tree ({res.tree.size} nodes, depth {res.tree.depth}),"
                     " verified:")
        lines.extend("    " + ln for ln in res.tree.render().splitlines())
    if res.reason:
        lines.append(f"  {res.reason}")
    lines.append(f"  iterations {res.iterations}, oracle calls {res.oracle_calls} "
                 f"(bound {_num(res.oracle_call_bound)}), "
                 f"counterexamples found {len(res.counterexamples)}, "
                 f"boxes {len(res.boxes)}, L = {_g(res.lipschitz)}, {seconds(res.seconds)}")
    return "\n".join(lines)


def eps_text(eps: float | None) -> str:
    """The result's robustness margin: ``eps 0.1``, or what ``None`` means -- the method
    decides the exact Boolean question, with no margin (naive, memoryless, plain z3-direct,
    the reactive game on finite sets)."""
    return "exact, no eps margin" if eps is None else f"eps {eps:g}"


def seconds(t: float | None) -> str:
    """A duration for people: ``0.0283 s``, ``1.24 s``, ``125 s`` (3 significant digits)."""
    return "-" if t is None else f"{t:.3g} s"


def _g(x) -> str:
    return "-" if x is None else f"{x:.4g}" if isinstance(x, float) else str(x)


def _exact(v) -> str:
    """An exact value as ``p/q`` (with its float when that is not an integer), a float as
    before."""
    if not isinstance(v, Fraction):
        return f"{v:.6g}"
    return str(v) if v.denominator == 1 else f"{v} (~{float(v):.6g})"


def _num(n) -> str:
    if n is None:
        return "-"
    if n < 10**6:
        return f"{n}"
    return f"{float(n):.3g}" if n < 10**300 else f"~1e+{len(str(n)) - 1}"
