"""
The model guard: constant velocity goes out while the model does worse than it, measured live.

The node scores every model prediction and the constant-velocity path of the same object once
their future has been observed (``scoring``). Over that rolling window the guard compares the
two realized ADEs: when the model's is no longer within ``margin`` (a fraction) of constant
velocity's (``common.evidence.within``; a model whose error is not a number is not), every
target is published by constant velocity, flagged ``guard``; the model keeps running in the
shadow and keeps being scored, and once its ADE beats constant velocity's again (``beats``, no
margin) its paths go out again. The gap between the two thresholds (the margin) is the
hysteresis that keeps the guard from flapping on noise. It engages only on a half-full window,
so a few early predictions never decide.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from .scoring import OnlineScore
from ..common.evidence import beats, within


@dataclass
class GuardState:
    engaged: bool = False
    model_ade: float = math.nan
    cv_ade: float = math.nan
    samples: int = 0
    switches: int = 0

    def describe(self) -> str:
        return (f"realized ADE model {self.model_ade:.2f} m vs constant velocity "
                f"{self.cv_ade:.2f} m over the last {self.samples} scored predictions")


class ModelGuard:
    """Decides, after each scoring, whether the model's paths or constant velocity go out."""

    def __init__(self, enabled: bool = True, margin: float = 0.1):
        self.enabled = enabled
        self.margin = margin
        self.state = GuardState()

    def configure(self, enabled: bool, margin: float) -> None:
        """Apply the ``model_guard`` and ``guard_margin`` parameters."""
        self.enabled, self.margin = enabled, margin

    @property
    def engaged(self) -> bool:
        return self.enabled and self.state.engaged

    def decide(self, score: OnlineScore) -> str | None:
        """Re-decide from the score's window; return a log line when the decision changed."""
        model_ade, _, samples = score.model.summary()
        cv_ade, _, _ = score.constant_velocity.summary()
        state = self.state
        state.model_ade, state.cv_ade, state.samples = model_ade, cv_ade, samples
        if not self.enabled or samples < score.window // 2 or not math.isfinite(cv_ade):
            return None
        if not state.engaged and not within(model_ade, cv_ade, self.margin):
            state.engaged, state.switches = True, state.switches + 1
            return f"model guard engaged, publishing constant velocity: {state.describe()}"
        if state.engaged and beats(model_ade, cv_ade):
            state.engaged, state.switches = False, state.switches + 1
            return f"model guard released, publishing the model again: {state.describe()}"
        return None
