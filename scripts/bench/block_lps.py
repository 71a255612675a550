"""The window's worst-case LPs re-solved step to step: synth.blocklp.BlockLPs against HiGHS
warm-started from its last basis, on the LPs a closed-loop run asks (issue 18, latency).

``python -m scripts.bench.block_lps [--scenario follow] [--adversaries a,b] [--steps 40]``
runs rhsim's loop on the scenario (H = 10), records every set of constants ``beta`` its
block of worst-case LPs is solved at, then re-solves that sequence twice in the same
process: with one HiGHS block-diagonal model (``changeRowsBounds`` + ``run`` from the last
basis, as synth.linear did before issue 18's dual simplex) and with ``BlockLPs`` (from the
same first bases). Both answers are compared (optimum values to 1e-9) and the per-step
times printed: all steps, the steps where no basis changed, and those that needed pivots.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import synth.linear as lin
from scenarios.library import get_scenario
from scripts.comparators.bench_compare import run_one
from synth.blocklp import BlockLPs


def record(scenario: str, adversaries: list[str], steps: int) -> list[dict]:
    """Each block of LPs the runs solved: its matrix, box, costs, first bases and betas."""
    seen: dict[int, dict] = {}
    orig = BlockLPs.solve

    def solve(self, beta, max_pivots=None):
        entry = seen.setdefault(id(self), dict(lps=self, betas=[]))
        entry["betas"].append(np.array(beta))
        return orig(self, beta) if max_pivots is None else orig(self, beta, max_pivots)

    first: dict[int, tuple] = {}
    init = BlockLPs.__init__

    def capture(self, A, lo, hi, C, cols, rows):
        init(self, A, lo, hi, C, cols, rows)
        first[id(self)] = (A, lo, hi, C, np.array(cols), np.array(rows))

    BlockLPs.solve, BlockLPs.__init__ = solve, capture
    try:
        sc = get_scenario(scenario).with_settings({"steps": str(steps), "horizon": "10"})
        for adv in adversaries:
            lin.forget()
            run_one(sc, "rhc", adv, 0)
    finally:
        BlockLPs.solve, BlockLPs.__init__ = orig, init
    return [dict(first=first[k], betas=v["betas"]) for k, v in seen.items() if k in first]


def highs_model(A, lo, hi, C, cols, rows):
    import highspy

    B, (m, n) = C.shape[0], A.shape
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    for opt in ("primal_feasibility_tolerance", "dual_feasibility_tolerance"):
        h.setOptionValue(opt, 1e-10)
    h.addVars(n * B, np.tile(lo, B), np.tile(hi, B))
    r, c = np.nonzero(A)
    per = np.bincount(r, minlength=m)
    starts = np.concatenate([[0], np.cumsum(np.tile(per, B))[:-1]]).astype(np.int32)
    idx = np.concatenate([c + b * n for b in range(B)]).astype(np.int32)
    h.addRows(m * B, np.full(m * B, -np.inf), np.full(m * B, np.inf), len(idx), starts, idx,
              np.tile(A[r, c], B))
    h.changeColsCost(C.size, np.arange(C.size, dtype=np.int32), C.ravel())
    basis = highspy.HighsBasis()
    basis.col_status = [highspy.HighsBasisStatus(int(s)) for s in cols.ravel()]
    basis.row_status = [highspy.HighsBasisStatus(int(s)) for s in rows.ravel()]
    h.setBasis(basis)
    return h


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.bench.block_lps",
                                description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="follow")
    p.add_argument("--adversaries", default="worst-case,stop-and-go,hard-brake,random")
    p.add_argument("--steps", type=int, default=40)
    a = p.parse_args(argv)
    import highspy

    blocks = record(a.scenario, a.adversaries.split(","), a.steps)
    t_h, t_b, pivots = [], [], []
    for blk in blocks:
        A, lo, hi, C, cols, rows = blk["first"]
        B, m = C.shape[0], A.shape[0]
        h = highs_model(A, lo, hi, C, cols, rows)
        lps = BlockLPs(A, lo, hi, C, cols.reshape(B, -1), rows.reshape(B, -1))
        for beta in blk["betas"]:
            t = time.perf_counter()
            h.changeRowsBounds(B * m, np.arange(B * m, dtype=np.int32), np.tile(beta, B),
                               np.full(B * m, np.inf))
            h.run()
            t_h.append(time.perf_counter() - t)
            assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
            ref = (C * np.array(h.getSolution().col_value).reshape(B, -1)).sum(axis=1)
            before = lps.basic.copy()
            t = time.perf_counter()
            got = lps.solve(beta)
            t_b.append(time.perf_counter() - t)
            if got is None:  # as synth.linear does: HiGHS's bases seed a new one
                basis = h.getBasis()
                lps = BlockLPs.from_highs(A, lo, hi, C, basis.col_status, basis.row_status)
                pivots.append(-1)
                continue
            pivots.append(int(np.any(lps.basic != before)))
            assert np.allclose((C * got[0]).sum(axis=1), ref, atol=1e-9, rtol=0)
    t_h, t_b, piv = 1000 * np.array(t_h), 1000 * np.array(t_b), np.array(pivots)
    print(f"{a.scenario}, adversaries {a.adversaries}: {len(blocks)} block sets, "
          f"{len(piv)} solves of {C.shape[0]} LPs x {A.shape[0]} rows x {A.shape[1]} columns")
    print("| steps | n | HiGHS warm [ms] median / mean | BlockLPs [ms] median / mean |")
    print("|---|---|---|---|")
    for name, sel in (("all", piv > -2), ("no basis change", piv == 0),
                      ("pivots", piv == 1), ("gave up (HiGHS)", piv == -1)):
        if sel.any():
            print(f"| {name} | {int(sel.sum())} | {np.median(t_h[sel]):.2f} / "
                  f"{t_h[sel].mean():.2f} | {np.median(t_b[sel]):.2f} / {t_b[sel].mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
