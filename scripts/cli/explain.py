"""Why a receding-horizon run started on the fallback, in words, from the step's record.

At every step the loop tries its tiers in order (:func:`mpc.tiers.tier_order`: open-loop
plans, then affine causal strategies, then the previous plan shifted) and plays
``Spec.safe_action``, uncertified, only when none of them is certified
(:mod:`mpc.tiers.fallback`). A step's :class:`mpc.records.StepRecord` keeps every failed
attempt typed (:class:`mpc.records.Failed`: tier, :class:`mpc.records.Failure`, candidate),
so what was tried and why each tier ended is read from the record, never assumed:

- a tier **refuted** (:attr:`Failure.REFUTED`) proved that no candidate *of its kind* wins
  the window (the solver's "none": no open-loop plan, resp. no affine causal strategy, has
  worst-case robustness >= eps; Lemma 2). Only when every kind that can win was tried and
  refuted is "none of these kinds exists" said -- and never "no safe controller exists",
  which no tier decides;
- a tier that ran out of its oracle-call or wall-clock budget, or whose solver gave up, proved
  nothing: a safe controller may exist ("not proven within the budget");
- a tier switched off, or with nothing to try, was not tried.
"""

from __future__ import annotations

from collections.abc import Sequence

from mpc.records import Decision, Failed, Failure, StepRecord

#: What each tier searches, as the message names it.
KINDS = {Decision.DOMINANT: "open-loop plans", Decision.REACTIVE: "affine causal strategies",
         Decision.SHIFTED: "the previous plan, shifted"}
#: The same, one of them (a conclusion names what does not exist).
KIND = {Decision.DOMINANT: "open-loop plan", Decision.REACTIVE: "affine causal strategy"}
#: The failures that leave the question open (the budget or the solver ended the attempt).
UNDECIDED = (Failure.CALLS, Failure.TIME, Failure.GAVE_UP)
#: The failures that mean the tier was not tried at all.
NOT_TRIED = (Failure.OFF, Failure.NOTHING)


def failure_text(f: Failed, config: dict) -> str:
    """One failed attempt in words, with the budget that ended it."""
    if f.failure == Failure.REFUTED and (f.candidate is not None or f.tier not in KIND):
        # one candidate (a hint, the feedback law, the shifted plan) ruled out, not the kind
        return (f"{f.candidate}: " if f.candidate is not None else "") + \
            "refuted (this candidate does not win the window)"
    what = {
        Failure.REFUTED: "proven: none has worst-case robustness >= eps (Lemma 2)",
        Failure.CALLS: "not proven within the budget: the oracle-call budget ran out "
        f"(max_calls = {config.get('max_calls', '?')})",
        Failure.TIME: "not proven within the budget: the wall-clock budget ran out "
        f"(budget = {_g(config.get('budget'))} s)",
        Failure.GAVE_UP: "not decided: the solver gave up (Z3 answered unknown)",
        Failure.VACUOUS: "found one, but it wins only because the assumption cannot hold",
        Failure.NOT_CERTIFIED: "found one, but the executed floats fail the exact check",
        Failure.NOTHING: "nothing to try (no previous plan)",
        Failure.OFF: "off (--set reactive=false)" if f.tier == Decision.REACTIVE else "off",
    }[f.failure]
    return f"{f.candidate}: {what}" if f.candidate is not None else what


def tier_lines(failures: Sequence[Failed], config: dict) -> list[str]:
    """One line per tier tried, in order: what it searches and why it ended (each candidate
    that failed, the last being what ended the tier)."""
    by_tier: dict[Decision, list[Failed]] = {}
    for f in failures:
        by_tier.setdefault(f.tier, []).append(f)
    return [f"{tier} ({KINDS.get(tier, tier)}): "
            + "; ".join(failure_text(f, config) for f in fs) for tier, fs in by_tier.items()]


def conclusion(failures: Sequence[Failed], config: dict) -> str:
    """What the failed attempts prove about the step, and no more."""
    ended = {f.tier: f for f in failures}  # each tier's last attempt ended it
    last = {t: f.failure for t, f in ended.items()}
    # a proof of none is the tier's own search refuted, not one candidate of it
    refuted = [t for t, f in ended.items() if f.failure == Failure.REFUTED and t in KIND
               and f.candidate is None]
    if any(f in UNDECIDED for f in last.values()):
        proven = "".join(f" (no {KIND[t]} wins: proven)" for t in refuted)
        off = "".join(f"; {KINDS[t]} were off" for t, f in last.items() if f == Failure.OFF)
        return (f"not proven within the budget{proven}: a safe controller may exist from this "
                f"state (raise --set max_calls=... or budget=...){off}")
    if refuted:
        text = ("proven: no " + " and no ".join(KIND[t] for t in refuted)
                + f" of horizon {config.get('horizon', 'H')} wins the window (Lemma 2)")
        open_kinds = [f"{KINDS[t]} {'were off' if last[t] == Failure.OFF else 'were not ruled out'}"
                      for t in KIND if t in last and t not in refuted]
        return text + (f"; {' and '.join(open_kinds)}, and may exist" if open_kinds else "")
    if any(f in (Failure.VACUOUS, Failure.NOT_CERTIFIED, Failure.REFUTED)
           for f in last.values()):
        return ("the candidates tried did not pass the exact certificate; nothing proves "
                "that none exists")
    return "no tier was tried"


def safe_action_text(scenario) -> str:
    """The scenario's ``Spec.safe_action`` in words (its spec family's law)."""
    from scenarios.specs import BandSpec, GapSpec

    family = getattr(scenario, "family", None)
    if isinstance(family, BandSpec):
        return ("the band's feedback law a = kp (gap - d_mid) + kv (vl - v), clipped "
                "(BandSpec.law)")
    if isinstance(family, GapSpec):
        return "full braking, then the stopping input (GapSpec.safe_action)"
    return "Spec.safe_action"


def explain_start(record: StepRecord, scenario, config: dict) -> list[str]:
    """The lines of ``rhsim run``'s summary for a run whose step 0 fell back: what was
    played, what was tried and why each tier ended, and what that proves."""
    u = ", ".join(f"{float(v) + 0.0:.2f}" for v in record.u)
    return [f"nothing certified at step 0: the uncertified safe action was played "
            f"(u = {u} m/s^2, {safe_action_text(scenario)})",
            *(f"  {line}" for line in tier_lines(record.tiers, config)),
            f"  so: {conclusion(record.tiers, config)}"]


def _g(x) -> str:
    return "?" if x is None else f"{float(x):g}"


__all__ = ["KIND", "KINDS", "conclusion", "explain_start", "failure_text", "not_covered_line",
           "safe_action_text", "tier_lines"]


def not_covered_line(steps: list[int]) -> str:
    """The summary's line for the certified steps whose executed disturbance broke the
    assumption they were certified under (``summary.json``'s ``assumption_broken_steps``,
    from the records' ``assumption_held``): their certificates do not cover what happened
    (docs/design.md, 'Meaningful certificates'). The car-following summary's
    (:func:`scripts.cli.run.format_summary`) and the lane change's
    (:mod:`scripts.cli.lane_change`)."""
    shown = ", ".join(str(k) for k in steps[:10])
    more = f" and {len(steps) - 10} more" if len(steps) > 10 else ""
    return (f"NOT COVERED {len(steps)} certified step{'s' if len(steps) != 1 else ''} "
            f"({shown}{more}): the executed disturbance broke the assumption "
            f"{'they were' if len(steps) != 1 else 'it was'} certified under "
            "(assumption_held false in certificates.jsonl)")
