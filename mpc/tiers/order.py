"""The tier order of a spec and a config, as data (:func:`tier_order`)."""

from __future__ import annotations

from ..config import RHCConfig
from ..records import Decision
from ..spec import Spec
from .base import Off, Tier
from .dominant import DominantTier
from .fallback import FallbackTier
from .reactive import FeedbackTier, SearchTier
from .shifted import ShiftedTier


def tier_order(spec: Spec, config: RHCConfig) -> list[Tier]:
    """The tiers a step tries, in order: the feedback law's cheap reactive candidates first
    when the spec has one (its reactive goal) and the reactive tier is on; the open-loop plan;
    the affine strategy search, then trees of affine nodes up to ``config.reactive_depth`` (or
    "reactive: off"); the shifted plan; the fallback."""
    order: list[Tier] = []
    if config.reactive and spec.feedback is not None:
        order.append(FeedbackTier())
    order.append(DominantTier(config.method))
    order.append(SearchTier(config.reactive_depth) if config.reactive else Off(Decision.REACTIVE))
    order += [ShiftedTier(), FallbackTier()]
    return order


__all__ = ["tier_order"]
