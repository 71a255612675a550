"""The benchmarks behind BENCHMARKS.md, one module each (``python -m scripts.bench.NAME``),
sharing :mod:`scripts.bench.harness` and the problem families of
:mod:`scripts.bench.problems`; no benchmark imports another."""
