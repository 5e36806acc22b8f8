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
    assert status.rollbacks == 0 and core.watch.kept == 1
    assert status.swap_watch == "start"  # kept: from now on judged against the start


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
    # not watched, but judged against the model the site started from all the same
    assert core.status().swap_watch == ("watching" if watch else "start")


def drive(core, start: int, steps: int) -> None:
    for k in range(start, start + steps):
        feed_straight_road(core, steps=1, start=k)
        while core.tick() is not None:
            core.score_pending()


@pytest.mark.parametrize("learnt_m, rolled_back", [(2.0, True), (0.0, False)])
def test_a_learnt_model_that_drifts_below_the_start_goes_back_to_it(learnt_m, rolled_back):
    """A resumed model (not watched) and, later, one that slowly drifts: the same rule."""
    start = offset_model(0.5)
    core = Predictor(start, None, min_history_steps=10, adaptation_watch_predictions=WATCH)
    started = core.models.main
    core.models.swap(core.models.prepare(offset_model(learnt_m)), watch=False)
    drive(core, 0, 90)
    status = core.status()
    if rolled_back:
        assert core.models.main is started and status.start_rollbacks == 1 == status.rollbacks
        assert "to the one the site started from" in status.last_rollback
        assert status.swap_watch == ""  # the start is live: nothing to judge it against
    else:
        assert core.models.main is not started and status.start_rollbacks == 0
        assert status.swap_watch == "start"
        shadow = core.shadows.entries[core.watch.START]
        assert shadow.runner is started and shadow.score.samples >= WATCH


def test_a_swap_is_judged_against_the_model_it_replaced_not_the_start_meanwhile():
    core = Predictor(offset_model(0.0), None, min_history_steps=10,
                     adaptation_watch_predictions=WATCH)
    core.models.swap(core.models.prepare(offset_model(0.5)), watch=False)
    drive(core, 0, 14)
    assert core.status().swap_watch == "start"
    core.models.swap(core.models.prepare(offset_model(0.4)))  # a better learnt model
    drive(core, 14, 3)
    assert core.status().swap_watch == "watching"
    assert set(core.shadows.entries) == {core.watch.NAME}  # one judge at a time


def test_a_prior_that_proves_worse_is_no_longer_the_start():
    core = Predictor(offset_model(0.0), None, min_history_steps=10,
                     adaptation_watch_predictions=WATCH)
    configured = core.models.main
    core.models.swap(core.models.prepare(offset_model(2.0)), start=True)  # the prior, watched
    drive(core, 0, 90)
    assert core.models.main is configured and core.models.started["main"] is configured
    assert core.status().start_rollbacks == 0 and core.status().rollbacks == 1


@pytest.mark.parametrize("new_offset_m, rolled_back", [(1.01, False), (1.05, True)])
def test_a_swap_within_the_margin_is_kept_and_one_beyond_it_is_rolled_back(
        new_offset_m, rolled_back):
    # realized ADE 1.0 m for the replaced model: 1 % worse is within adaptation_margin (2 %)
    core, before = run(offset_model(1.0), offset_model(new_offset_m))
    assert (core.models.main is before) is rolled_back
    assert core.status().rollbacks == int(rolled_back) and core.watch.kept == int(not rolled_back)
