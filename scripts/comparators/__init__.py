"""Benchmark comparators (issue 18, "Figures"): what a control engineer would write instead of
rhsim's certified receding-horizon loop, run side by side with it.

- :mod:`scripts.comparators.robust_mpc`: a robust linear MPC for car following, one QP per
  step (cvxpy + Clarabel), constraint tightening against the lead's worst case and a braking
  terminal constraint;
- :mod:`scripts.comparators.tube_mpc`: a rigid-tube MPC (Chisci, Rossiter and Zappa 2001) for
  the platoon's gap band;
- :mod:`scripts.comparators.bench_compare`: the sweep that prints the tables.

Both controllers are user controllers (:mod:`scenarios.controllers`):
``rhsim run follow --controller scripts/comparators/robust_mpc.py:RobustMPC``. They need
cvxpy and clarabel (not a dependency of rhsim itself).
"""
