"""ReCoG network, graphs and checkpoints."""
from __future__ import annotations

import itertools

import pytest
from recog_ros.common.errors import CheckpointError
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import random_graph_batch
import torch


@pytest.mark.parametrize("variant, rnn, gnn, inputs", list(itertools.product(
    ("R", "GR", "GH"), ("gru", "lstm"), ("gat", "gcn"), ("d2", "d4", "d5"))))
def test_every_combination_predicts_the_right_shape_and_round_trips(tmp_path, rng, variant, rnn,
                                                                    gnn, inputs):
    config = ModelConfig(variant=variant, rnn=rnn, gnn=gnn, inputs=inputs, th=4, tf=6)
    model = ReCoG(config).eval()
    graph = random_graph_batch(config, rng)
    with torch.no_grad():
        paths, logits = model(graph)
    assert paths.shape == (3, 1, 6, 2) and torch.isfinite(paths).all()
    assert torch.equal(logits, torch.zeros(3, 1))  # one mode, probability 1
    save_checkpoint(tmp_path / "m.pt", model, {"note": "test"})
    loaded, payload = load_checkpoint(tmp_path / "m.pt")
    assert loaded.config == config and payload["data_summary"] == {"note": "test"}
    assert payload["version"] == 2 and "modes" not in payload["config"]  # as before modes
    with torch.no_grad():
        again = loaded(graph)
    assert torch.equal(again[0], paths) and torch.equal(again[1], logits)  # same after reload


def test_graph_edges_equal_the_papers_edge_set(rng):
    config = ModelConfig(variant="GH", th=3, tf=2)
    counts = (0, 2, 3)
    graph = random_graph_batch(config, rng, counts)
    edges = set(map(tuple, graph.edge_index.T.tolist()))
    expected, start = set(), 0
    for n_neighbours in counts:
        n = n_neighbours + 2               # target + neighbours + map node
        v = [start + k for k in range(n)]  # v[0] target, v[-1] map
        expected |= {(v[0], v[j]) for j in range(n - 1)}   # e_1j, j = 1..N-1 (self included)
        expected |= {(v[j], v[0]) for j in range(n)}       # e_j1, j = 1..N
        start += n
    assert edges == expected and graph.edge_index.shape[1] == len(expected)  # no duplicates
    # node types: vehicle [0, 1], map [1, 0]
    x = graph.x_template
    assert x[graph.map_node, -2:].tolist() == [[1.0, 0.0]] * 3
    assert (x[graph.vehicle_node, -2:] == torch.tensor([0.0, 1.0])).all()
    gr = random_graph_batch(ModelConfig(variant="GR", th=3, tf=2), rng, counts)
    assert gr.edge_index.max() < sum(counts) + len(counts)  # no map node in the vehicle-only graph


def test_corrupt_missing_and_mismatched_checkpoints_fail_clearly(tmp_path):
    model = ReCoG(ModelConfig(variant="GR", th=4, tf=6))
    good = tmp_path / "good.pt"
    save_checkpoint(good, model, {})
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="truncated or corrupt") as info:
        load_checkpoint(truncated)
    assert str(truncated) in str(info.value)
    payload = torch.load(good, weights_only=True)
    payload["config"]["variant"] = "GH"  # weights of GR under a GH config
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="weights do not match the config GH"):
        load_checkpoint(tmp_path / "mismatch.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a recog_ros checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
