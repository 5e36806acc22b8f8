"""
How sure a multi-mode model may be: a temperature on its scores, fitted on held-out data.

The scores are trained by a cross-entropy on which mode was best, beside a regression that moves
the modes under them, so the probabilities come out too sure or too unsure by a factor no loss
term fixes. Temperature scaling (Guo et al., 2017) divides the logits by one number T, chosen on
data the model did not train on; the order of the modes (and so the most likely path) is
unchanged. T is the one that minimises the expected calibration error of the top mode (below),
the figure a planner reads: the usual criterion, the negative log-likelihood of the min-FDE mode
over all modes, made a six-mode GH's top mode worse calibrated in a pilot (docs/model.md), as
it also weighs the modes a planner reads least. ``recog train`` fits it after a K > 1 training
on its validation recordings and stores it in the model config (``mode_temperature``);
``recog calibrate`` fits it for a checkpoint on any sample cache.

The measure is the expected calibration error of the top mode: over ``ECE_BINS`` equal bins of
its probability, the gap between the mean probability and how often the top mode was the min-FDE
mode, weighed by the bin's share of the cases. ``recog eval``'s reliability table, ``recog
calibrate``, ``recog adapt`` and the live worker all read it from here, bins and all.
"""
from __future__ import annotations

import numpy as np

from ..common.metrics import displacement_errors

ECE_BINS = 10
#: the temperatures tried, log-spaced (a grid is exact enough for one number and cannot diverge)
TEMPERATURES = np.exp(np.linspace(np.log(0.25), np.log(4.0), 121))


def best_mode(modes: np.ndarray, future: np.ndarray) -> np.ndarray:
    """(N,) index of the mode whose last point is nearest the true last point (min-FDE)."""
    return displacement_errors(modes[:, :, -1], future[:, None, -1]).argmin(1)


def top_mode_bins(probabilities: np.ndarray, best: np.ndarray, bins: int = ECE_BINS
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    (p_top, hit, bin) of each case: the top mode's probability, whether it was the min-FDE mode.

    The one binning of the project: ``bins`` equal bins of [0, 1], the last one closed. The
    calibration error and the reliability table (:func:`reliability`) both use it, so a table
    printed next to an error is of the same bins.
    """
    top = probabilities.argmax(1)
    p_top = probabilities[np.arange(len(top)), top]
    hit = (top == best).astype(np.float64)
    return p_top, hit, np.clip((p_top * bins).astype(np.int64), 0, bins - 1)


def expected_calibration_error(probabilities: np.ndarray, best: np.ndarray,
                               bins: int = ECE_BINS) -> float:
    """ECE of the top mode's probability against its being the min-FDE mode (0: calibrated)."""
    if len(best) == 0:
        return float("nan")
    p_top, hit, index = top_mode_bins(probabilities, best, bins)
    count = np.bincount(index, minlength=bins)
    gap = np.abs(np.bincount(index, p_top, bins) - np.bincount(index, hit, bins))
    return float(gap.sum() / count.sum())


def reliability(probabilities: np.ndarray, best: np.ndarray, bins: int = ECE_BINS
                ) -> list[dict]:
    """Tabulate reliability: per bin, the cases, their mean top probability, how often best."""
    p_top, hit, index = top_mode_bins(probabilities, best, bins)
    rows = []
    for b in range(bins):
        pick = index == b
        rows.append({"p_from": round(b / bins, 3), "p_to": round((b + 1) / bins, 3),
                     "n": int(pick.sum()),
                     "mean_p": float(p_top[pick].mean()) if pick.any() else None,
                     "best_share": float(hit[pick].mean()) if pick.any() else None})
    return rows


def top_mode_ece(modes: np.ndarray, probabilities: np.ndarray, future: np.ndarray) -> float:
    """ECE of the top mode of (N, K, T, 2) ``modes`` against the (N, T, 2) ``future``."""
    return expected_calibration_error(probabilities, best_mode(modes, future))


def rescale(probabilities: np.ndarray, factor: float) -> np.ndarray:
    """Give the probabilities softmax(logits / T) would give at ``factor`` times their T."""
    logp = np.log(np.clip(probabilities.astype(np.float64), 1e-12, None)) / factor
    logp -= logp.max(1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(1, keepdims=True)


def fit_factor(probabilities: np.ndarray, best: np.ndarray) -> float:
    """Find the factor on the temperature that minimises the top mode's calibration error."""
    errors = [expected_calibration_error(rescale(probabilities, t), best) for t in TEMPERATURES]
    return float(TEMPERATURES[int(np.argmin(errors))])


def calibrate(model, samples, device: str = "cpu") -> dict:
    """
    Fit ``model``'s temperature on ``samples`` and return it with the ECE before and after.

    The model's config is not changed here: the caller stores ``temperature`` in the checkpoint
    (``learning.train.calibrate_checkpoint``).
    """
    from ..accel.predict import predict_modes
    modes, probabilities = predict_modes(model, samples, device=device)
    best = best_mode(modes, samples.future)
    factor = fit_factor(probabilities, best)
    before = model.config.mode_temperature
    return {"samples": int(len(best)), "temperature_before": before,
            "temperature": float(np.clip(before * factor, 0.05, 20.0)),
            "ece_before": expected_calibration_error(probabilities, best),
            "ece_after": expected_calibration_error(rescale(probabilities, factor), best)}
