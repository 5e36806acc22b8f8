"""After a swap the replaced model predicts in the shadow; a swap that proves worse is undone."""
from __future__ import annotations

import pytest
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from test_core import feed_straight_road
import torch

WATCH = 40  # predictions of both models on the same targets before the swap is judged


def offset_model(lateral_m: float) -> ReCoG:
    """Make a model whose every path is constant velocity shifted ``lateral_m`` sideways."""
    model = ReCoG(ModelConfig(variant="R", th=10, tf=10, output="cv_offset"))
    with torch.no_grad():
        model.fc4.weight.zero_()
        model.fc4.bias.copy_(torch.tensor([0.0, lateral_m / 10.0] * 1))  # OUTPUT_SCALE 10
    return model.eval()


def run(first: ReCoG, second: ReCoG, steps: int = 60):
    """Feed straight traffic, swap ``second`` in after 20 steps, tick on; return the core."""
    core = Predictor(first, None, min_history_steps=10, adaptation_watch_predictions=WATCH)
    before = core.models.main
    feed_straight_road(core, steps=20)
    while core.tick() is not None:
        core.score_pending()
    core.models.swap(core.models.prepare(second))
    for k in range(20, 20 + steps):
        feed_straight_road(core, steps=1, start=k)
        while core.tick() is not None:
            core.score_pending()
    return core, before


def test_a_swap_to_a_worse_model_is_rolled_back_and_said():
    core, before = run(offset_model(0.0), offset_model(2.0))
    status = core.status()
    assert status.rollbacks == 1 and core.models.main is before
    assert "rolled back the swap of the main model" in status.last_rollback
    assert status.swap_watch == ""  # judged: nothing in the shadow any more


def test_a_swap_to_a_better_model_is_kept():
    core, _ = run(offset_model(2.0), offset_model(0.0))
    status = core.status()
    assert status.rollbacks == 0 and core.watch.kept == 1 and status.swap_watch == ""


def test_the_watch_waits_for_enough_paired_predictions():
    core, before = run(offset_model(0.0), offset_model(2.0), steps=16)
    assert core.status().swap_watch == "watching" and core.models.main is not before
    shadow, = core.shadows.entries.values()
    assert 0 < shadow.score.samples < WATCH
    assert shadow.score.a.cumulative()[0] < shadow.score.b.cumulative()[0]


@pytest.mark.parametrize("watch", [True, False])
def test_a_resumed_model_is_not_watched(watch):
    core = Predictor(offset_model(0.0), None, min_history_steps=10)
    core.models.swap(core.models.prepare(offset_model(1.0)), watch=watch)
    feed_straight_road(core, steps=12)
    core.tick()
    assert core.status().swap_watch == ("watching" if watch else "")
