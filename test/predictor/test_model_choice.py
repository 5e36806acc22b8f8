"""With a map, the node publishes whichever of its map and no-map models does better live."""
from __future__ import annotations

from recog_ros.learning.sanity import straight_road_raster
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from test_core import feed_straight_road
import torch

WINDOW = 20  # scored pairs in the choice's window (it decides on a full one)


def offset_model(variant: str, lateral_m: float) -> ReCoG:
    """Make a model whose every path is constant velocity shifted ``lateral_m`` sideways."""
    model = ReCoG(ModelConfig(variant=variant, th=10, tf=10, output="cv_offset"))
    with torch.no_grad():
        model.fc4.weight.zero_()
        model.fc4.bias.copy_(torch.tensor([0.0, lateral_m / 10.0]))  # the OUTPUT_SCALE
    return model.eval()


def drive(core: Predictor, start: int, steps: int) -> None:
    for k in range(start, start + steps):
        feed_straight_road(core, steps=1, start=k)
        while core.tick() is not None:
            core.score_pending()


def choosing(gh_offset: float, gr_offset: float, **settings) -> Predictor:
    return Predictor(offset_model("GH", gh_offset), straight_road_raster(), min_history_steps=10,
                     no_map_model=offset_model("GR", gr_offset), model_choice_window=WINDOW,
                     guard_margin=0.1, model_guard=False, **settings)


def test_the_better_model_is_published_and_the_switch_said():
    core = choosing(1.0, 0.0)
    drive(core, 0, 40)
    status = core.status()
    assert status.choice == "GR" and status.choice_switches == 1
    assert "publishing GR instead of GH" in core.choice.last
    assert core.models.current(True) is core.models.no_map
    before = core.tick()  # drained: the next update comes with the next frame
    feed_straight_road(core, steps=1, start=40)
    result = core.tick()
    assert before is None and abs(result.paths[:4, 1:, 1] - result.paths[:4, :1, 1]).max() < 1e-6


def test_a_switch_waits_for_a_full_window_however_much_better_the_shadow_is():
    core = choosing(5.0, 0.0)  # GR far better from its first scored pair
    seen_before_switch = []
    for k in range(60):
        drive(core, k, 1)
        shadow = core.shadows.entries.get("choice")
        if core.status().choice_switches == 0 and shadow is not None:
            seen_before_switch.append(shadow.score.a.summary()[2])
    assert core.status().choice == "GR" and core.status().choice_switches == 1
    assert seen_before_switch and max(seen_before_switch) < WINDOW
    assert any(0 < n < WINDOW for n in seen_before_switch)  # better, but not enough evidence


def test_within_the_margin_nothing_switches_and_back_needs_the_margin_too():
    core = choosing(1.0, 0.95)  # GR better, but by less than the margin (10 %)
    drive(core, 0, 40)
    assert core.status().choice == "GH" and core.status().choice_switches == 0
    core = choosing(1.0, 0.5)
    drive(core, 0, 40)
    assert core.status().choice == "GR"
    drive(core, 40, 40)  # GH in the shadow, worse: stays out
    assert core.status().choice == "GR" and core.status().choice_switches == 1
    # the map model becomes better by more than the margin: it goes out again
    core.models.swap(core.models.prepare(offset_model("GH", 0.1)), watch=False)
    drive(core, 80, 40)
    status = core.status()
    assert status.choice == "GH" and status.choice_switches == 2


def test_no_choice_turned_off_and_the_choice_runs_while_the_map_model_learns():
    core = choosing(1.0, 0.0, model_choice=False)
    drive(core, 0, 40)
    assert core.status().choice == "" and not core.shadows.entries
    # learning on (the default): the map model learns, the choice goes on judging it
    core = choosing(1.0, 0.0, adaptation=True)
    drive(core, 0, 40)
    assert core.status().choice == "GR" and core.models.current(True) is core.models.no_map
    # a swap of the learning map model: the new one goes into the shadow on a fresh window
    learnt = core.models.prepare(offset_model("GH", 0.0))
    core.models.swap(learnt, watch=True)
    drive(core, 40, 3)
    assert core.shadows.entries["choice"].runner is learnt
    assert core.shadows.entries["choice"].score.samples < WINDOW


def test_a_shadow_that_raises_is_removed_and_said_and_the_output_goes_on(monkeypatch):
    from recog_ros.predictor.shadow import Shadows
    core = choosing(1.0, 0.0)

    def broken(*args, **kwargs):
        raise RuntimeError("injected shadow failure")
    monkeypatch.setattr(Shadows, "_paths", staticmethod(broken))
    said, published = [], []
    for k in range(21):
        feed_straight_road(core, steps=1, start=k)
        while (result := core.tick()) is not None:
            published.append(result.paths.shape[0])
            said.append(core.score_pending() or "")  # the shadow runs here, after the output
    failures = [text for text in said if "injected shadow failure" in text]
    assert len(failures) == 1 and "removed" in failures[0]  # said once
    assert published and all(count > 0 for count in published)  # every output went out
    assert core.shadows.failures == 1 and not core.shadows.entries  # not put back
    assert core.status().choice == "GH" and core.status().choice_switches == 0
    assert core.status().shadow_failures == 1
