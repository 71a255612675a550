"""Reactive synthesis (decision trees, :func:`synth.solvers.reactive.solve_reactive`) against
Z3's own nested-quantifier solving of ``∃u0 ∀w0 ∃u1 ∀w1 .. rho(phi) >= eps`` on car
following.

    python -m scripts.bench.reactive [--horizons 2-10] [--timeout 120] [--out BENCHMARKS.md]

Model: states gap [m], v [m/s], vl [m/s]; ego acceleration a in [-6, 3], lead acceleration
al in [-2, 2] [m/s^2]; A = [[1,-0.2,0.2],[0,1,0],[0,0,1]], B = [-0.0133, 0.2, 0],
C = [0.0133, 0, 0.2] (T = 0.2 s). x0 = (gap 20, v 20, vl 21.5).

Spec (H steps): ``G[1,H](vl >= 0) -> (G[1,H](gap >= 5) & F[1,H](v - vl >= -0.5 & v - vl <=
0.5))``: keep 5 m and eventually match the lead's speed to 0.5 m/s, assuming the lead never
reverses. A monotone goal such as ``F(v >= 25 | gap >= 40)`` would have a dominant
controller whenever it has a reactive one; on this instance no controller exists for H <= 5
and a dominant one from H = 6 on (proof: docs/design.md, section 'Why the reactive benchmark
has no reactive-only instance').

Z3 answers only yes/no (and a u_0); solve_reactive returns the whole strategy (a verified
tree). Each run is a fresh process, stopped at the timeout.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from fractions import Fraction

from scripts.bench.harness import machine, table

EPS = Fraction(1, 20)


def problem(H: int):
    from synth import Problem
    from synth.systems import LinearSystem

    sysm = LinearSystem([[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]], [[-0.0133], [0.2], [0]],
                        [[0.0133], [0], [0.2]], states=["gap", "v", "vl"], inputs=["a"],
                        disturbances=["al"])
    f = (f"G[1,{H}](vl >= 0) -> (G[1,{H}](gap >= 5) & "
         f"F[1,{H}](v - vl >= -0.5 & v - vl <= 0.5))")
    return Problem(system=sysm, x0=[20, 20, 21.5], bounds={"a": [-6, 3], "al": [-2, 2]},
                   formula=f, horizon=H, eps=EPS)


def run_reactive(H: int, timeout: float) -> dict:
    from synth import solve

    p = problem(H)
    t = time.perf_counter()
    r = solve(p, game="reactive", eps=EPS, timeout_s=timeout)
    return {"verdict": r.verdict, "seconds": time.perf_counter() - t,
            "calls": r.oracle_calls, "size": r.tree.size if r.tree else None}


def run_z3(H: int, timeout: float) -> dict:
    import z3

    from synth.arena import Arena
    from synth.smt import at_least, in_set

    p = problem(H)
    ar = Arena(p, "u")
    body = at_least(p.formula, ar.sym_trace(ar.ctrl_flat, ar.adv_flat), EPS)
    for t in reversed(range(H)):
        dw = z3.And(in_set(ar.w_vars[t], [p.set_at(n, t) for n in p.system.disturbances]))
        du = z3.And(in_set(ar.u_vars[t], [p.set_at(n, t) for n in p.system.inputs]))
        body = z3.Exists(ar.u_vars[t], z3.And(du, z3.ForAll(ar.w_vars[t], z3.Implies(dw, body))))
    s = z3.Solver()
    s.set("timeout", int(timeout * 1000))
    s.add(body)
    t0 = time.perf_counter()
    r = s.check()
    verdict = "yes" if r == z3.sat else "no" if r == z3.unsat else "timeout"
    return {"verdict": verdict,
            "seconds": time.perf_counter() - t0, "calls": 1, "size": None}


def _child(fn, H, timeout, q):
    q.put(fn(H, timeout))


def isolated(fn, H: int, timeout: float) -> dict:
    """Run in a fresh process, killed after ``timeout`` (+ a grace second)."""
    q: mp.Queue = mp.Queue()
    pr = mp.Process(target=_child, args=(fn, H, timeout, q))
    t0 = time.perf_counter()
    pr.start()
    pr.join(timeout + 5)
    if pr.is_alive():
        pr.kill()
        pr.join()
        return {"verdict": "timeout", "seconds": time.perf_counter() - t0, "calls": None,
                "size": None}
    try:
        out = q.get(timeout=1)
    except Exception:  # noqa: BLE001 - a crashed child
        return {"verdict": "error", "seconds": time.perf_counter() - t0, "calls": None,
                "size": None}
    if out["seconds"] > timeout:
        out["verdict"] = "timeout"
    return out


HEAD = ("H", "solve_reactive", "tree size", "seconds", "oracle calls", "Z3 nested", "Z3 seconds")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m scripts.bench.reactive", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", default="2-10")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--out", default=None, help="append the table to this markdown file")
    args = ap.parse_args(argv)
    lo, _, hi = args.horizons.partition("-")
    rows = []
    print(table(HEAD, []))
    z3_dead = False
    for H in range(int(lo), int(hi or lo) + 1):
        r = isolated(run_reactive, H, args.timeout)
        z = ({"verdict": "timeout (skipped)", "seconds": None} if z3_dead
             else isolated(run_z3, H, args.timeout))
        z3_dead = z3_dead or z["verdict"].startswith("timeout")
        zs = "-" if z["seconds"] is None else f"{z['seconds']:.2f}"
        row = table(HEAD, [[H, r["verdict"], r["size"] or "-", f"{r['seconds']:.2f}",
                            r["calls"] or "-", z["verdict"], zs]]).splitlines()[-1]
        print(row, flush=True)
        rows.append(row)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write("\n".join(rows) + "\n")
    print(f"# {machine()}, timeout {args.timeout} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
