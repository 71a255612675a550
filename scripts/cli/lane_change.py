"""``rhsim run lane-change``: the lane-change scenario (:mod:`scenarios.lanechange`) through
``rhsim run``'s options (``--seed``, ``--adversary``, ``--controller rhc|idm``, ``--set``,
``--steps``, ``--horizon``, ``--eps``, ``--out``, ``--force``, ``--gif``, ``--json``,
``--quiet``) and its run directory (:class:`scripts.cli.run.RunDir`)."""

from __future__ import annotations

import json


def cmd_run_lane_change(args, _out_dir, parse_settings, _finite) -> int:
    """Run it; ``rhsim run``'s run-directory, ``--set`` parser and JSON helpers are passed
    in (:mod:`scripts.cli.run` calls this: no import back)."""
    from scenarios.lanechange import BUNDLED_FILE, load_lane_change, run_lane_change
    from scripts.plots.animation import write_animation
    from scripts.plots.trajectory import plot_trajectory

    path = BUNDLED_FILE if args.scenario == "lane-change" else args.scenario
    sc = load_lane_change(path)
    settings = parse_settings(args.settings)
    for key in ("steps", "horizon", "eps"):
        if getattr(args, key) is not None:
            settings[key] = str(getattr(args, key))
    if settings:
        sc = sc.with_settings(settings)
    with _out_dir(args, sc) as rundir:
        res = run_lane_change(sc, args.seed, controller=args.controller,
                              adversary=args.adversary, gif=args.gif)
        out = rundir.staging()
        res.write(out)
        summary = res.summary()
        plot_trajectory(out / "trajectory.csv", summary, out / "trajectory.png")
        if args.gif:
            write_animation(res.frames, out / "episode", fps=sc.policy_frequency)
        final = rundir.commit()
    if args.json:
        print(json.dumps(_finite({**summary, "out": str(final)}), allow_nan=False, default=str))
    elif args.quiet:
        print(final)
    else:
        v = summary["verdicts"]
        print(f"{sc.name} seed {args.seed} ({args.controller} vs {res.adversary}): "
              f"lane_changed {summary['lane_changed']} (at {summary['lane_change_time']} s), "
              f"collided {summary['collided']}, robustness {summary['robustness']:.4g}; "
              + ", ".join(f"{k} {n}" for k, n in v.items())
              + f"; latency median {summary['step_latency_ms']['median']:.0f} ms -> {final}")
        if summary.get("assumption_broken_steps"):
            from scripts.cli.explain import not_covered_line

            print(f"  {not_covered_line(summary['assumption_broken_steps'])}")
    return 0
