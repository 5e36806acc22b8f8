"""
The live gate's second and third rules (``learning.rounds.Gate``, ``learning.sanity``).

The reference set is judged against the configured model; the kinematic sanity cases against
what the start passed.
"""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.learning.rounds import Gate
from recog_ros.learning.sanity import case_samples, CASES, judge, straight_road_raster
from recog_ros.model.network import ModelConfig, ReCoG
import torch

TH = TF = 10


def offset_model(lateral_m: float) -> ReCoG:
    """Make a model whose every path is constant velocity shifted ``lateral_m`` sideways."""
    model = ReCoG(ModelConfig(variant="R", th=TH, tf=TF, output="cv_offset"))
    with torch.no_grad():
        model.fc4.weight.zero_()
        model.fc4.bias.copy_(torch.tensor([0.0, lateral_m / 10.0]))  # OUTPUT_SCALE 10
    return model.eval()


def straight(speed: float, lateral: float = 0.0, cars: int = 1) -> np.ndarray:
    steps = np.arange(1, TF + 1) * 0.1
    return np.stack([np.stack([speed * steps, np.full(TF, lateral)], 1)] * cars)


@pytest.mark.parametrize("case, paths, passed", [
    (CASES[0], straight(0.0), True), (CASES[0], straight(2.0), False),      # it drove 2 m
    (CASES[1], straight(6.0), True), (CASES[1], straight(7.0), False),      # 17 % too fast
    (CASES[1], straight(6.0, lateral=2.0), False),                          # out of its lane
    (CASES[4], straight(3.0, cars=6), True), (CASES[4], straight(7.0, cars=6), False)])
def test_a_path_that_breaks_a_case_s_rule_is_judged_failed(case, paths, passed):
    ok, said = judge(case, paths, TF)
    assert ok is passed and said


def test_a_candidate_that_fails_a_case_its_start_passed_is_refused_by_name():
    start = offset_model(0.0)  # constant velocity: passes every case
    gate = Gate(start, start)
    assert len(gate.required) == len(CASES)
    reason, figures = gate.refusal(offset_model(2.0), {"ade": 0.5}, {"ade": 1.0})
    assert reason == "sanity" and figures["broken"] == ["sanity"]
    assert any("keeps its speed and lane" in name for name in figures["sanity_failed"])
    assert gate.refusal(offset_model(0.5), {"ade": 0.5}, {"ade": 1.0})[0] is None


def test_the_reference_rule_compares_with_the_configured_model_not_the_live_one():
    reference = case_samples(CASES[2], TH, TF, straight_road_raster())
    configured, live = offset_model(1.0), offset_model(3.0)   # ADE 1 m and 3 m there
    gate = Gate(live, configured, share=0.25, reference=reference)
    assert gate.baseline == pytest.approx(1.0, abs=1e-3)
    # 2 m beats the live model (3 m) but is more than 25 % above the configured one (1 m)
    reason, figures = gate.refusal(offset_model(2.0), {"ade": 2.0}, {"ade": 3.0})
    assert reason == "reference" and figures["reference_base_ade_m"] == pytest.approx(1.0, 1e-3)
    assert gate.refusal(offset_model(1.2), {"ade": 1.2}, {"ade": 3.0})[0] is None
