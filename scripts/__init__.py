"""The ``rhsim`` command and the tools around the library: :mod:`scripts.cli` (the command,
one module per subcommand), :mod:`scripts.sweep` (many episodes on a pool or Ray),
:mod:`scripts.plots` (the figures), :mod:`scripts.bench` (the benchmarks behind
BENCHMARKS.md), :mod:`scripts.audit` (the independent re-check of a recorded run) and
:mod:`scripts.checks` (command-line value checks). Nothing below the CLI imports it."""
