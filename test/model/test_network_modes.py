"""K-mode ReCoG: the option, its loss, its ranking and its checkpoints."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recog_ros.common.errors import CheckpointError
from recog_ros.learning.train import initial_model
from recog_ros.model import checkpoint
from recog_ros.model.checkpoint import load_checkpoint, PACKAGED, PACKAGED_SINGLE, save_checkpoint
from recog_ros.model.loss import ade_loss, multimodal_loss
from recog_ros.model.modes import ranked_modes
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import random_graph_batch
import torch


@pytest.mark.parametrize("modes", [0, -1, 2.0, True, "6"])
def test_modes_must_be_a_whole_number_of_at_least_one(modes):
    with pytest.raises(ValueError, match="modes must be a whole number of at least 1"):
        ModelConfig(modes=modes)


@pytest.mark.parametrize("variant", ["R", "GR", "GH"])
@pytest.mark.parametrize("decoder", ["heads", "embedding"])
def test_k_modes_come_out_with_scores_and_share_everything_else(rng, variant, decoder):
    """Only the mode parts differ from the single-mode network: FC4's width, scores, embedding."""
    single = ReCoG(ModelConfig(variant=variant, th=4, tf=6))
    multi = ReCoG(ModelConfig(variant=variant, th=4, tf=6, modes=3, mode_decoder=decoder)).eval()
    graph = random_graph_batch(multi.config, rng)
    with torch.no_grad():
        paths, logits = multi(graph)
    assert paths.shape == (3, 3, 6, 2) and logits.shape == (3, 3)
    assert torch.isfinite(paths).all() and torch.isfinite(logits).all()
    shapes = {name: value.shape for name, value in single.state_dict().items()}
    differ = {name for name, value in multi.state_dict().items()
              if shapes.get(name) != value.shape}
    assert all(name.startswith(("mode_scores.", "mode_embedding.")) or name.startswith("fc4.")
               for name in differ)
    assert ("fc4.weight" in differ) == (decoder == "heads")
    # the modes differ from the first step (no collapse to begin with)
    assert float((paths[:, 1:] - paths[:, :1]).abs().max()) > 1e-3


def test_the_single_mode_loss_is_the_ade_loss_bit_for_bit(rng):
    model = ReCoG(ModelConfig(th=4, tf=6))
    graph = random_graph_batch(model.config, rng)
    future = torch.randn(3, 6, 2)
    paths, logits = model(graph)
    assert torch.equal(multimodal_loss(paths, logits, future), ade_loss(paths[:, 0], future))


def test_winner_takes_all_pulls_only_each_samples_best_mode():
    future = torch.zeros(2, 4, 2)
    paths = torch.stack([torch.full((2, 4, 2), offset) for offset in (3.0, 0.5, -2.0)], 1)
    paths.requires_grad_(True)
    logits = torch.zeros(2, 3, requires_grad=True)
    multimodal_loss(paths, logits, future).backward()
    moved = paths.grad.abs().sum(dim=(2, 3))
    assert moved[:, 1].gt(0).all() and moved[:, [0, 2]].eq(0).all()
    assert logits.grad[:, 1].lt(0).all()  # the winner's score rises
    # with the top mode's term, the mode scored most likely is pulled too
    paths.grad, logits = None, torch.tensor([[5.0, 0.0, 0.0]] * 2)
    multimodal_loss(paths, logits, future, top_weight=1.0).backward()
    assert paths.grad.abs().sum(dim=(2, 3))[:, 0].gt(0).all()


def test_with_the_end_point_weighed_in_the_winner_is_the_mode_that_ends_where_the_future_does():
    future = torch.zeros(1, 10, 2)
    near_all_along = torch.zeros(1, 10, 2)
    near_all_along[:, -1] = 3.0                      # ADE 0.42, FDE 4.2
    near_at_the_end = torch.full((1, 10, 2), 0.7)
    near_at_the_end[:, -1] = 0.0                     # ADE 0.89, FDE 0
    for weight, winner in ((0.0, 0), (1.0, 1)):
        paths = torch.stack([near_all_along, near_at_the_end], 1).requires_grad_(True)
        multimodal_loss(paths, torch.zeros(1, 2), future, endpoint_weight=weight).backward()
        moved = paths.grad.abs().sum(dim=(2, 3))[0]
        assert moved[winner] > 0 and moved[1 - winner] == 0, weight


def test_a_temperature_changes_how_sure_the_modes_are_never_their_order():
    paths = torch.arange(3.0).view(1, 3, 1, 1).expand(2, 3, 4, 2).clone()
    logits = torch.tensor([[0.0, 2.0, 1.0], [3.0, -1.0, 0.5]])
    plain, p1 = ranked_modes(paths, logits)
    hot, p2 = ranked_modes(paths, logits, temperature=2.0)
    torch.testing.assert_close(plain, hot)
    assert (p2[:, 0] < p1[:, 0]).all()  # a higher temperature is less sure of the top mode
    torch.testing.assert_close(p2.sum(1), torch.ones(2))


def test_modes_are_ranked_most_likely_first_with_probabilities_that_sum_to_one():
    paths = torch.arange(3.0).view(1, 3, 1, 1).expand(2, 3, 4, 2).clone()
    logits = torch.tensor([[0.0, 2.0, 1.0], [3.0, -1.0, 0.5]])
    ranked, probabilities = ranked_modes(paths, logits)
    assert ranked[:, :, 0, 0].tolist() == [[1.0, 2.0, 0.0], [0.0, 2.0, 1.0]]
    assert (probabilities[:, :-1] >= probabilities[:, 1:]).all()
    torch.testing.assert_close(probabilities.sum(1), torch.ones(2))
    assert torch.equal(paths[torch.arange(2), logits.argmax(1)], ranked[:, 0])


def test_a_k_mode_checkpoint_round_trips_and_an_old_loader_refuses_it(tmp_path, rng,
                                                                      monkeypatch):
    model = ReCoG(ModelConfig(variant="GR", th=4, tf=6, modes=4)).eval()
    save_checkpoint(tmp_path / "k4.pt", model, {})
    loaded, payload = load_checkpoint(tmp_path / "k4.pt")
    assert payload["version"] == 3 and payload["config"]["modes"] == 4
    assert loaded.config.modes == 4
    graph = random_graph_batch(model.config, rng)
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(model(graph), loaded(graph)))
    # a recog_ros from before modes read versions 1 and 2 only: one line, no network built
    monkeypatch.setattr(checkpoint, "READABLE_VERSIONS", (1, 2))
    with pytest.raises(CheckpointError, match="checkpoint version 3 is not supported"):
        load_checkpoint(tmp_path / "k4.pt")


@pytest.mark.skipif(not PACKAGED_SINGLE.is_file(), reason="packaged model not built yet")
def test_a_single_mode_model_starts_a_k_mode_one_with_its_own_weights():
    single, _ = load_checkpoint(PACKAGED_SINGLE)
    widened, _ = initial_model(PACKAGED_SINGLE, modes=6)
    assert widened.config.modes == 6 and widened.training
    own = widened.state_dict()
    for name, value in single.state_dict().items():
        if name.startswith("fc4."):
            assert own[name].shape[0] == 6 * value.shape[0]
        else:
            assert torch.equal(own[name], value), name
    assert np.isclose(widened.config.neighbour_radius_m, single.config.neighbour_radius_m)


def test_a_packaged_models_bare_file_name_names_it_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert checkpoint.resolve(None) == PACKAGED
    assert checkpoint.resolve(PACKAGED.name) == PACKAGED
    assert checkpoint.resolve("elsewhere/" + PACKAGED.name) == Path("elsewhere/" + PACKAGED.name)
    (tmp_path / PACKAGED.name).write_bytes(b"")  # a file here of that name is that file
    assert checkpoint.resolve(PACKAGED.name) == Path(PACKAGED.name)
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_checkpoint("no_such_model.pt")
