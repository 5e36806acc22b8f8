"""
When a fine-tuned model is better than the one it started from, by what the node publishes.

Both ways of adapting to a site use this rule: ``recog adapt`` choosing its epoch, and the live
worker accepting a candidate.

A model is scored on samples it did not train on: its most likely mode (``~/predictions``)
and, for K > 1, its modes and their probabilities (brier-minFDE).
"""
from __future__ import annotations

from ..accel.predict import most_likely_ade
from ..common.evidence import beats, MARGIN, within


def validation_scores(model, samples) -> dict[str, float]:
    """
    Score a model as candidates are judged on a slice: its most likely mode, and K > 1 modes.

    A K > 1 model publishes all its modes and their probabilities, so it is scored on them too:
    brier-minFDE, the final error of its best mode plus how unsure it was of that mode; and,
    not judged but reported, ``ece``: whether its probabilities still hold on these samples
    (the top mode's expected calibration error, ``learning.calibration``).
    """
    if model.config.modes == 1:
        return {"ade": most_likely_ade(model, samples)}
    from .calibration import top_mode_ece
    from .evaluate import benchmark_metrics
    from ..accel.predict import predict_modes
    modes, probabilities = predict_modes(model, samples)
    scored = benchmark_metrics(modes, probabilities, samples.future, samples.tf)
    return {"ade": scored["top_ADE"], "brier_min_fde": scored["brier_minFDE"],
            "ece": top_mode_ece(modes, probabilities, samples.future)}


def accept_scores(candidate: dict[str, float], live: dict[str, float],
                  margin: float = MARGIN) -> bool:
    """
    Whether a candidate goes live by :func:`validation_scores`' figures.

    One path: its ADE beats the live model's by the margin (``common.evidence.beats``). K modes:
    brier-minFDE beats it by the margin, and the most likely mode's ADE (``~/predictions``) is
    finite and not worse (``within``, no allowance).
    """
    if "brier_min_fde" not in live:
        return beats(candidate["ade"], live["ade"], margin)
    return (beats(candidate["brier_min_fde"], live["brier_min_fde"], margin)
            and within(candidate["ade"], live["ade"]))
