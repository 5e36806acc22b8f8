"""
The packaged models on constructed traffic, the no-map path and the model guard.

Kinematic sanity: a standing car stays, a car cruising on a straight lane keeps its speed and
lane, and slow traffic is not predicted at free-flow speed; with a map (GH on a straight road)
and without (GR, the node's no-map path); for the single-mode models and for the six-mode ones
(their most likely mode, the path ``~/predictions`` carries).
"""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.common.frames import STEP_NS
from recog_ros.learning.sanity import straight_road_raster
from recog_ros.model.checkpoint import (load_checkpoint, PACKAGED_MODES, PACKAGED_MODES_NO_MAP,
                                        PACKAGED_SINGLE, PACKAGED_SINGLE_NO_MAP)
from recog_ros.model.fit import ModelMismatch
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from recog_ros.predictor.guard import ModelGuard
from recog_ros.predictor.result import GUARD, MODEL
from recog_ros.predictor.scoring import OnlineScore

packaged = pytest.mark.skipif(not (PACKAGED_SINGLE.is_file() and PACKAGED_SINGLE_NO_MAP.is_file()),
                              reason="packaged models not built yet")
TH, TF = 30, 50


def predict_once(predictor: Predictor, cars: dict[str, tuple[float, float, float]]):
    """Feed Th steps of cars driving along +x: label -> (start x, y, speed); return the tick."""
    for k in range(TH + 1):
        for label, (x0, y, speed) in cars.items():
            predictor.observe(label, "car", k * STEP_NS, x0 + speed * k * 0.1, y, speed, 0.0,
                              0.0)
    result = None
    while (newer := predictor.tick()) is not None:
        result = newer
    assert result is not None and (result.reason == MODEL).all()
    return result


@pytest.fixture(params=["K1", "K6"])
def kind(request) -> str:
    """Which packaged pair: the single-mode models or the six-mode ones."""
    if request.param == "K6" and not (PACKAGED_MODES.is_file() and
                                      PACKAGED_MODES_NO_MAP.is_file()):
        pytest.skip("six-mode models not packaged")
    return request.param


def packaged_predictor(with_map: bool, kind: str = "K1") -> Predictor:
    """Set up the packaged models as the node runs them: GH on a straight road, or GR."""
    main, no_map = ((PACKAGED_SINGLE, PACKAGED_SINGLE_NO_MAP) if kind == "K1"
                    else (PACKAGED_MODES, PACKAGED_MODES_NO_MAP))
    gh, _ = load_checkpoint(main)
    if with_map:
        predictor = Predictor(gh, straight_road_raster(), model_guard=False)
    else:
        gr, _ = load_checkpoint(no_map)
        predictor = Predictor(gh, None, no_map_model=gr, model_guard=False)
    assert predictor.status().active_variant == ("GH" if with_map else "GR")
    return predictor


NO_MAP = pytest.param(False, id="no map (GR)")
STRAIGHT_MAP = pytest.param(True, id="straight road (GH)")


@packaged
@pytest.mark.parametrize("with_map", [NO_MAP, STRAIGHT_MAP])
def test_a_car_that_stood_still_alone_stays_within_one_metre(with_map, kind):
    result = predict_once(packaged_predictor(with_map, kind), {"car/1": (0.0, -1.75, 0.0)})
    moved = np.linalg.norm(result.paths[0] - result.paths[0, 0], axis=1).max()
    assert moved < 1.0, f"a standing car moved {moved:.2f} m in 5 s"


@packaged
@pytest.mark.parametrize("with_map, speed", [
    pytest.param(False, 6.0, id="no map (GR), 6 m/s"),
    pytest.param(False, 10.0, id="no map (GR), 10 m/s"),
    pytest.param(False, 14.0, id="no map (GR), 14 m/s"),
    pytest.param(True, 6.0, id="straight road (GH), 6 m/s"),
    pytest.param(True, 10.0, id="straight road (GH), 10 m/s"),
    pytest.param(True, 14.0, id="straight road (GH), 14 m/s")])
def test_a_car_at_constant_speed_on_a_straight_lane_keeps_its_speed_and_lane(
        with_map, speed, kind):
    result = predict_once(packaged_predictor(with_map, kind), {"car/1": (-40.0, -1.75, speed)})
    path = result.paths[0]
    final_speed = np.linalg.norm(path[TF] - path[TF - 10])  # over the last second
    assert abs(final_speed - speed) <= 0.1 * speed, \
        f"{speed} m/s became {final_speed:.2f} m/s at 5 s"
    sideways = np.abs(path[:, 1] - path[0, 1]).max()
    assert sideways < 1.75, f"drifted {sideways:.2f} m sideways at {speed} m/s"


@packaged
@pytest.mark.parametrize("with_map", [NO_MAP, STRAIGHT_MAP])
def test_slow_traffic_is_not_predicted_at_free_flow_speed(with_map, kind):
    # a queue creeping at 2-4 m/s, 8 m apart, in one lane
    cars = {f"car/{i}": (-60.0 + 8.0 * i, -1.75, speed)
            for i, speed in enumerate([2.0, 2.5, 3.0, 3.5, 4.0, 3.0])}
    result = predict_once(packaged_predictor(with_map, kind), cars)
    for label, path in zip(result.labels, result.paths):
        mean_speed = np.linalg.norm(path[TF] - path[0]) / (TF * 0.1)
        assert mean_speed < 6.0, (f"{label} at {cars[label][2]} m/s predicted to average "
                                  f"{mean_speed:.2f} m/s over 5 s")


def test_no_map_predictions_are_the_no_map_model_s_and_a_map_switches_back():
    gh, gr = ReCoG(ModelConfig(th=10, tf=12)), ReCoG(ModelConfig(variant="GR", th=10, tf=12))
    switching = Predictor(gh, None, no_map_model=gr, min_history_steps=10)
    alone = Predictor(gr, None, min_history_steps=10)
    cars = {f"car/{i}": (10.0 * i, 0.0, 8.0) for i in range(3)}
    for predictor in (switching, alone):
        for k in range(11):
            for label, (x0, y, speed) in cars.items():
                predictor.observe(label, "car", k * STEP_NS, x0 + speed * k * 0.1, y, speed,
                                  0.0, 0.0)
    assert switching.status().active_variant == "GR"
    assert "without a map: GR" in switching.models.describe()
    np.testing.assert_allclose(switching.tick().paths, alone.tick().paths, atol=1e-6)
    switching.raster = straight_road_raster()
    assert switching.status().active_variant == "GH"
    with pytest.raises(ModelMismatch, match="no-map model must be of the same Tf as the main "
                       "model: it is GR Th=10 Tf=20, the main model GH Th=10 Tf=12"):
        Predictor(gh, None, no_map_model=ReCoG(ModelConfig(variant="GR", th=10, tf=20)))
    with pytest.raises(ModelMismatch, match="no-map model must be a GR or R model"):
        Predictor(gh, None, no_map_model=gh)


class _Scores:
    """An OnlineScore whose windowed ADEs the test sets."""

    def __init__(self, window=100):
        self.score = OnlineScore(5, window)

    def set(self, model_ade: float, cv_ade: float, n: int = 100) -> OnlineScore:
        for store, ade in ((self.score.model, model_ade), (self.score.constant_velocity, cv_ade)):
            store.add(np.full(n, ade), np.full(n, ade))
        return self.score


def test_the_guard_engages_beyond_the_margin_and_releases_only_when_the_model_is_better():
    scores, guard = _Scores(), ModelGuard(enabled=True, margin=0.2)
    assert guard.decide(scores.set(1.1, 1.0, n=40)) is None   # window under half full
    assert guard.decide(scores.set(1.1, 1.0)) is None         # worse, within the margin
    assert not guard.engaged
    line = guard.decide(scores.set(1.5, 1.0))
    assert guard.engaged and "engaged" in line and "1.50 m" in line and "1.00 m" in line
    assert guard.decide(scores.set(1.1, 1.0)) is None and guard.engaged  # hysteresis
    assert "released" in guard.decide(scores.set(0.8, 1.0)) and not guard.engaged
    assert guard.state.switches == 2
    guard.enabled = False
    guard.decide(scores.set(5.0, 1.0))
    assert not guard.engaged


def test_a_model_of_random_weights_is_guarded_and_runs_on_in_the_shadow():
    torch = pytest.importorskip("torch")
    torch.manual_seed(3)
    model = ReCoG(ModelConfig(variant="R", th=10, tf=10))
    for p in model.parameters():  # random and large: far from any road
        p.data.normal_(0.0, 0.5)
    predictor = Predictor(model, None, min_history_steps=10, score_window=20)
    cars = {f"car/{i}": (12.0 * i, 3.5 * (i % 2), 9.0) for i in range(4)}
    reasons, changes = [], []
    for k in range(60):
        for label, (x0, y, speed) in cars.items():
            predictor.observe(label, "car", k * STEP_NS, x0 + speed * k * 0.1, y, speed, 0.0, 0.0)
        while True:
            guarded = predictor.guard.engaged  # decided by the scores before this tick
            if (result := predictor.tick()) is None:
                break
            reasons.append(result.reason.copy())
            if predictor.guard_change:
                changes.append(predictor.guard_change)
            if guarded:
                # what goes out is constant velocity, exact on this road
                np.testing.assert_allclose(result.paths[:, -1, 0] - result.paths[:, 0, 0],
                                           9.0, atol=1e-6)
    assert predictor.guard.engaged and len(changes) == 1 and "engaged" in changes[0]
    assert (reasons[-1] == GUARD).all() and any((r == MODEL).all() for r in reasons)
    model_ade, _, n = predictor.online_score.model.summary()
    cv_ade, _, _ = predictor.online_score.constant_velocity.summary()
    assert n == 20 and model_ade > 1.0 and cv_ade < 1e-6  # the shadow model is still scored
