"""Benchmark: vectorized STL robustness (synth.robustness) against the naive reference.

Run as ``python -m scripts.bench.robustness`` (``--help`` for options). On a random trace of
100,000 steps it times :func:`synth.robustness.robustness_trace` (best of several runs) on
formulas with nested G/F windows of 101 steps and an Until, and the naive per-step evaluator
:func:`synth.reference.robustness_naive` on a sample of steps; the naive cost of the whole trace
is the mean per-step cost on the sample times the number of steps (an extrapolation, reported as
such). Both must agree exactly on the sample. A second table times the two sliding-window
algorithms, which is where ``synth.robustness.SHORT_WINDOW`` comes from.

The figures are printed and written to the section "## STL robustness (vectorized vs naive)" of
``BENCHMARKS.md`` at the repository root (other sections are left alone).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from scripts.bench.harness import best_of, machine, parser, publish, table
from synth.reference import robustness_naive
from synth.robustness import (
    SHORT_WINDOW,
    _sliding_offsets,
    _van_herk,
    robustness,
    robustness_trace,
)
from synth.stl import F, Formula, G, U, conj, disj, horizon, pred

SECTION = "## STL robustness (vectorized vs naive)"


def formulas(w: int) -> dict[str, Formula]:
    """The benchmark formulas; ``w`` is the upper window bound (windows of ``w + 1`` steps)."""
    x_ge_0 = pred({"x": 1}, ">=", 0)
    y_le_1 = pred({"y": 1}, "<=", 1)
    x_minus_y = pred({"x": 1, "y": -1}, ">=", -2)
    until = U(5, w, pred({"x": 1}, ">=", -1), pred({"y": 1}, ">=", 2))
    phi1 = G(0, w, disj(F(0, w, x_ge_0), y_le_1))
    phi2 = F(0, w, G(0, w, x_minus_y))
    return {
        f"G[0,{w}](F[0,{w}](x >= 0) | y <= 1)": phi1,
        f"F[0,{w}] G[0,{w}](x - y >= -2)": phi2,
        f"(x >= -1) U[5,{w}] (y >= 2)": until,
        "conjunction of the three": conj(phi1, phi2, until),
    }


def bench_formulas(trace, w: int, repeat: int, sample: int) -> list[dict]:
    T = len(trace["x"])
    rows = []
    for name, phi in formulas(w).items():
        h = horizon(phi)
        n = T - h
        vec = robustness_trace(phi, trace)
        t_vec = best_of(lambda phi=phi: robustness_trace(phi, trace), repeat)
        ts = np.unique(np.linspace(0, n - 1, sample).astype(int))
        t0 = time.perf_counter()
        ref = np.array([robustness_naive(phi, trace, int(t)) for t in ts])
        per_t = (time.perf_counter() - t0) / len(ts)
        if not np.array_equal(ref, vec[ts]):
            raise SystemExit(f"MISMATCH on {name}: max |diff| {np.max(np.abs(ref - vec[ts]))}")
        t_one = best_of(lambda phi=phi, t=n // 2: robustness(phi, trace, t), repeat)
        rows.append(dict(name=name, h=h, n=n, vec=t_vec, per_t=per_t, naive=per_t * n,
                         speedup=per_t * n / t_vec, one=t_one, sample=len(ts)))
    return rows


def bench_windows(T: int, widths, repeat: int) -> list[dict]:
    x = np.random.default_rng(1).normal(size=T)
    rows = []
    for w in widths:
        ref = sliding_window_view(x, w).min(axis=1)
        assert np.array_equal(_van_herk(x, w, np.minimum, np.inf), ref)
        assert np.array_equal(_sliding_offsets(x, w, np.minimum), ref)
        rows.append(dict(
            w=w,
            herk=best_of(lambda w=w: _van_herk(x, w, np.minimum, np.inf), repeat),
            offs=best_of(lambda w=w: _sliding_offsets(x, w, np.minimum), repeat),
            swv=best_of(lambda w=w: sliding_window_view(x, w).min(axis=1), repeat),
        ))
    return rows


FORMULA_HEAD = ("formula", "horizon", "t evaluated", "vectorized, all t",
                "naive per t (sample)", "naive, all t (extrapolated)", "speed-up", "single t")
WINDOW_HEAD = ("window", "van Herk/Gil-Werman", "offset loop", "sliding_window_view")


def formula_cells(r: dict) -> list:
    cell = r["name"].replace("|", "\\|")  # a literal | would end the table cell
    return [f"`{cell}`", r["h"], f"{r['n']:,}", f"{r['vec'] * 1e3:.1f} ms",
            f"{r['per_t'] * 1e3:.1f} ms (n={r['sample']})", f"{r['naive']:,.0f} s",
            f"{r['speedup']:,.0f}x", f"{r['one'] * 1e3:.2f} ms"]


def window_cells(r: dict) -> list:
    return [r["w"], f"{r['herk'] * 1e3:.2f} ms", f"{r['offs'] * 1e3:.2f} ms",
            f"{r['swv'] * 1e3:.2f} ms"]


def render(rows, wrows, T: int, w: int, repeat: int) -> str:
    return "\n".join([
        SECTION,
        "",
        f"`python -m scripts.bench.robustness` -- machine: {machine()}.",
        "",
        f"Random trace of T = {T:,} steps (x, y i.i.d. normal, seed 0); windows of {w + 1} steps.",
        f"Vectorized: `robustness_trace` over all t, best of {repeat}. Naive: "
        "`synth.reference.robustness_naive` timed on an evenly spaced sample of t and "
        "**extrapolated** (mean per-t cost x number of t); it agreed exactly with the vectorized "
        "values on every sampled t. Single t: `robustness(phi, trace, t)` (evaluates only the "
        "slice t..t+horizon). The 2 cores are shared with other jobs, so timings vary by up to "
        "~2x between runs.",
        "",
        table(FORMULA_HEAD, map(formula_cells, rows), "lrrrrrrr"),
        "",
        f"Sliding-window min over T = {T:,} (best of {repeat}); `robustness` uses the offset loop "
        f"for windows <= SHORT_WINDOW = {SHORT_WINDOW} steps and van Herk/Gil-Werman above.",
        "",
        table(WINDOW_HEAD, map(window_cells, wrows), "rrrr"),
    ]) + "\n"


def main(argv=None) -> None:
    ap = parser("robustness", __doc__)
    ap.add_argument("--steps", type=int, default=100_000, help="trace length T")
    ap.add_argument("--window", type=int, default=100, help="upper bound b of the windows")
    ap.add_argument("--repeat", type=int, default=7, help="runs per vectorized timing (best)")
    ap.add_argument("--sample", type=int, default=20, help="steps t timed for the naive one")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    trace = {"x": rng.normal(size=args.steps), "y": rng.normal(size=args.steps)}
    rows = bench_formulas(trace, args.window, args.repeat, args.sample)
    wrows = bench_windows(args.steps, (4, 16, 32, 64, 101, 1001), args.repeat)
    publish(SECTION, render(rows, wrows, args.steps, args.window, args.repeat), args)


if __name__ == "__main__":
    main()
