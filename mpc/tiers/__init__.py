"""The loop's tiers, one module each, tried in the order of :func:`mpc.tiers.order.tier_order`:
:mod:`~mpc.tiers.reactive` (the feedback law's candidates, and the affine strategy search),
:mod:`~mpc.tiers.dominant` (the open-loop plan), :mod:`~mpc.tiers.shifted` and
:mod:`~mpc.tiers.fallback`; :mod:`~mpc.tiers.base` holds the protocol, the per-step context and
the typed outcomes."""
