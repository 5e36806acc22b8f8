"""The temperature fit and the expected calibration error of the top mode."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.learning.calibration import (ECE_BINS, expected_calibration_error, fit_factor,
                                            reliability, rescale)


def _softmax(logits):
    e = np.exp(logits - logits.max(1, keepdims=True))
    return e / e.sum(1, keepdims=True)


def test_a_temperature_fitted_on_overconfident_scores_undoes_it(rng):
    logits = rng.normal(size=(20000, 6)) * 1.5
    truth = _softmax(logits)
    best = np.array([rng.choice(6, p=p) for p in truth])   # outcomes drawn from the true p
    sure = _softmax(logits * 2.0)                           # the model: twice too sure
    assert expected_calibration_error(sure, best) > 0.1
    factor = fit_factor(sure, best)
    assert abs(factor - 2.0) < 0.15
    assert expected_calibration_error(rescale(sure, factor), best) < 0.02
    # the order of the modes never changes
    np.testing.assert_array_equal(rescale(sure, factor).argmax(1), sure.argmax(1))


def test_calibrated_scores_keep_a_temperature_of_one_and_a_small_error(rng):
    p = _softmax(rng.normal(size=(20000, 4)))
    best = np.array([rng.choice(4, p=row) for row in p])
    assert abs(fit_factor(p, best) - 1.0) < 0.1
    assert expected_calibration_error(p, best) < 0.02


def test_the_reliability_table_is_binned_as_the_calibration_error():
    rng = np.random.default_rng(3)
    probabilities = rng.dirichlet(np.ones(6) * 0.5, size=400)
    best = rng.integers(0, 6, size=400)
    table = reliability(probabilities, best)
    assert len(table) == ECE_BINS and sum(row["n"] for row in table) == 400
    from_table = sum(row["n"] * abs(row["mean_p"] - row["best_share"])
                     for row in table if row["n"]) / 400
    assert from_table == pytest.approx(expected_calibration_error(probabilities, best))
