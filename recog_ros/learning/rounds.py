"""
A live round: when it runs, how long it trains, and the gate its candidate must pass.

The live worker (``learning.live``) runs a round whenever :class:`Rounds` says one is due and
makes a candidate go live only when :class:`Gate` lets it; the prior a site builds is held to
the same gate.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from .acceptance import accept_scores
from .samples import SampleSet
from .sanity import failed_cases, passed_cases
from ..accel.predict import most_likely_ade
from ..common.evidence import MARGIN, within

SAMPLE_EVERY_S = 2.0       # how often the recorder is asked for finished samples
# a candidate at most this much worse (a fraction) than the configured model on the reference set
REFERENCE_SHARE = 1.0
BATCH = 64                 # samples of one training step


@dataclass(frozen=True)
class Rounds:
    """
    When a round trains and for how long: the node's ``adaptation_*`` round parameters.

    The first round runs once ``min_samples`` are stored; each next one once the store grew by
    ``growth`` of its size at the last round (at least ``MIN_NEW`` samples), so rounds come
    often while there is little to learn from and less often as the store fills. A round makes
    ``passes`` over the training part, at most ``max_steps`` batches of 64.
    """

    min_samples: int = 300
    growth: float = 0.25
    passes: float = 2.0
    max_steps: int = 1000
    MIN_NEW = 50

    @classmethod
    def of(cls, setup: dict) -> "Rounds":
        return cls(**setup.get("rounds", {}))

    def due(self, stored: int, added_since: int, stored_at_last: int | None) -> bool:
        """Whether a round should run now."""
        if stored < self.min_samples:
            return False
        if stored_at_last is None:
            return True
        return added_since >= max(self.MIN_NEW, self.growth * stored_at_last)

    def steps(self, train: int) -> int:
        """Batches of one round over ``train`` samples."""
        return int(min(self.max_steps, max(1, math.ceil(self.passes * train / BATCH))))


class Gate:
    """
    Whether a candidate goes live: all three of docs/interface.md's rules, each refusal named.

    ``validation``: it beats the live model on the newest slice by the margin (and is finite);
    ``reference``: on the reference set (``reference``) its ADE is at most ``share`` above the
    base model's (the checkpoint the node was configured with); ``sanity``: it passes every
    kinematic sanity case (``sanity``) its starting model passed. A refusal is counted by the
    first rule broken, in that order; the figures name every rule broken.
    """

    def __init__(self, start, base, margin: float = MARGIN, share: float = REFERENCE_SHARE,
                 reference: SampleSet | None = None):
        self.margin, self.share, self.reference = margin, share, reference
        self.required = passed_cases(start)
        self.baseline = (most_likely_ade(base, reference) if reference is not None else None)

    def refusal(self, candidate, candidate_scores: dict, live_scores: dict
                ) -> tuple[str | None, dict]:
        """
        Judge a candidate: (the first rule it breaks or None, the figures it was judged by).

        The scores are :func:`validation_scores`' on the newest slice, the candidate's and the
        live model's.
        """
        figures = {"validation_ade_before_m": live_scores["ade"],
                   "validation_ade_after_m": candidate_scores["ade"]}
        if "brier_min_fde" in live_scores:
            figures.update(validation_brier_min_fde_before_m=live_scores["brier_min_fde"],
                           validation_brier_min_fde_after_m=candidate_scores["brier_min_fde"],
                           validation_ece_before=live_scores["ece"],
                           validation_ece_after=candidate_scores["ece"])
        broken = ([] if accept_scores(candidate_scores, live_scores, self.margin)
                  else ["validation"])
        if self.reference is not None:
            ade = most_likely_ade(candidate, self.reference)
            figures.update(reference_ade_m=ade, reference_base_ade_m=self.baseline)
            if not within(ade, self.baseline, self.share):
                broken.append("reference")
        figures["sanity_failed"] = failed_cases(candidate, self.required)
        if figures["sanity_failed"]:
            broken.append("sanity")
        figures["broken"] = broken
        return (broken[0] if broken else None), figures
