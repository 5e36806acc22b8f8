"""ReCoG model, graphs, samples, checkpoints and evaluation."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from recog_ros.common.errors import CheckpointError
from recog_ros.data.interaction.tracks import Tracks
from recog_ros.learning.evaluate import (constant_velocity, displacement_metrics, evaluate,
                                         write_tables)
from recog_ros.learning.samples import build_recording_samples, build_samples
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.graph import build_graph_batch
from recog_ros.model.inference import InferenceModel, STAR_ATTENTION
from recog_ros.model.network import ade_loss, ModelConfig, ReCoG
from scenes import toy_tracks
import torch


def random_batch(config, rng, counts=(0, 2, 3)):
    b = len(counts)
    target = rng.normal(size=(b, config.th, 5)).astype(np.float32)
    neighbours = rng.normal(size=(sum(counts), config.th, 5)).astype(np.float32)
    patches = rng.uniform(size=(b, 160, 160)).astype(np.float32)
    return build_graph_batch(config, target, neighbours, np.array(counts), patches)


@pytest.mark.parametrize("variant, rnn, gnn, inputs", list(itertools.product(
    ("R", "GR", "GH"), ("gru", "lstm"), ("gat", "gcn"), ("d2", "d4", "d5"))))
def test_every_combination_predicts_the_right_shape_and_round_trips(tmp_path, rng, variant, rnn,
                                                                    gnn, inputs):
    config = ModelConfig(variant=variant, rnn=rnn, gnn=gnn, inputs=inputs, th=4, tf=6)
    model = ReCoG(config).eval()
    graph = random_batch(config, rng)
    with torch.no_grad():
        out = model(graph)
    assert out.shape == (3, 6, 2) and torch.isfinite(out).all()
    save_checkpoint(tmp_path / "m.pt", model, {"note": "test"})
    loaded, payload = load_checkpoint(tmp_path / "m.pt")
    assert loaded.config == config and payload["data_summary"] == {"note": "test"}
    with torch.no_grad():
        assert torch.equal(loaded(graph), out)  # identical predictions after reload


def test_graph_edges_equal_the_papers_edge_set(rng):
    config = ModelConfig(variant="GH", th=3, tf=2)
    counts = (0, 2, 3)
    graph = random_batch(config, rng, counts)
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
    gr = random_batch(ModelConfig(variant="GR", th=3, tf=2), rng, counts)
    assert gr.edge_index.max() < sum(counts) + len(counts)  # no map node in the vehicle-only graph


def rotated(tracks: Tracks, angle: float, about=(3.0, -7.0)) -> Tracks:
    c, s = np.cos(angle), np.sin(angle)
    x, y = tracks.x - about[0], tracks.y - about[1]
    out = tracks.select(np.arange(len(tracks)))
    out.x, out.y = c * x - s * y + about[0], s * x + c * y + about[1]
    out.vx, out.vy = c * tracks.vx - s * tracks.vy, s * tracks.vx + c * tracks.vy
    out.psi = (tracks.psi + angle + np.pi) % (2 * np.pi) - np.pi
    return out


def test_rotating_a_scene_changes_no_sample():
    tracks = toy_tracks()
    base = build_recording_samples(tracks, th=10, tf=20, stride_frames=10)
    assert base["target_hist"].shape[0] > 5 and base["neighbour_hist"].shape[0] > 0
    for angle in (0.7, np.pi / 2, -2.5):
        turned = build_recording_samples(rotated(tracks, angle), th=10, tf=20, stride_frames=10)
        for key in ("target_hist", "future", "neighbour_hist"):
            np.testing.assert_allclose(turned[key], base[key], atol=1e-6)
        np.testing.assert_array_equal(turned["neighbour_count"], base["neighbour_count"])


def test_samples_pad_and_mask_short_neighbour_histories():
    # car 2 starts at frame 5: at anchor t = 10 with Th = 10 its first 4 states are missing
    out = build_recording_samples(toy_tracks(), th=10, tf=20, stride_frames=10)
    first = np.flatnonzero(out["frame_id"] == 10)
    assert first.size
    masks = out["neighbour_mask"]
    assert (~masks).any(axis=1).any()
    assert (out["neighbour_hist"][~masks] == 0).all()


def test_tiny_dataset_is_overfit(toy_root, tmp_path):
    samples = build_samples(toy_root, None, th=10, tf=10, stride_s=0.5, progress=False)
    samples.save(tmp_path / "cache")
    from recog_ros.learning.train import make_batch
    torch.manual_seed(0)
    config = ModelConfig(variant="GH", th=10, tf=10)
    model = ReCoG(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    index = np.arange(len(samples))
    graph, future = make_batch(samples, index, config)
    model.eval()
    with torch.no_grad():
        first = ade_loss(model(graph), future).item()
    model.train()
    for _ in range(300):
        loss = ade_loss(model(graph), future)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        last = ade_loss(model(graph), future).item()
    assert last < first / 10


def test_training_augmentations_make_lone_and_standing_cars(toy_root):
    from recog_ros.learning.train import make_batch
    samples = build_samples(toy_root, None, th=10, tf=10, stride_s=0.5, progress=False)
    config = ModelConfig(variant="GR", th=10, tf=10)
    index = np.arange(len(samples))
    rng = np.random.default_rng(0)
    plain, plain_future = make_batch(samples, index, config)
    standing, standing_future = make_batch(samples, index, config, rng=rng, standing_share=1.0)
    assert samples.neighbours_of(index)[2].sum() > 0  # the toy scene has neighbours to remove
    assert plain_future.abs().sum() > 0 and standing_future.abs().sum() == 0
    # every target at rest at its own origin, and alone: one vehicle node per graph
    assert standing.num_nodes < plain.num_nodes
    assert standing.num_nodes == len(index)
    _, half_future = make_batch(samples, index, config, rng=rng, standing_share=0.5)
    still = (half_future.abs().sum(dim=(1, 2)) == 0).numpy()
    assert 0 < still.sum() < len(index)
    np.testing.assert_array_equal(half_future[~still].numpy(), plain_future[~still].numpy())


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


def test_metrics_and_table_layout(toy_root, tmp_path):
    future = np.zeros((2, 50, 2), np.float32)
    prediction = future.copy()
    prediction[:, :, 0] = 3.0
    prediction[:, :, 1] = 4.0
    metrics = displacement_metrics(prediction, future)
    assert metrics["ADE"] == pytest.approx(5.0) and metrics["DE@5s"] == pytest.approx(5.0)
    history = np.zeros((1, 3, 5), np.float32)
    history[0, -1, 2:4] = (2.0, -1.0)
    cv = constant_velocity(history, 10)
    np.testing.assert_allclose(cv[0, -1], (2.0, -1.0))  # 1 s at (2, -1) m/s
    samples = build_samples(toy_root, None, th=10, tf=30, stride_s=1.0, progress=False)
    samples.save(tmp_path / "cache")
    model = ReCoG(ModelConfig(variant="GH", th=10, tf=30))
    save_checkpoint(tmp_path / "gh.pt", model, {})
    rows = evaluate(tmp_path / "cache", [tmp_path / "gh.pt", tmp_path / "gh.pt"])
    methods = {r["method"] for r in rows}
    assert methods == {"CV", "GH", "GH-gru-gat-d4"}
    markdown = write_tables(rows, tmp_path / "table", tmp_path / "table.json")
    assert "| ALL | CV |" in markdown and "DE@3s" in markdown and "DE@4s" not in markdown
    assert (tmp_path / "table.csv").read_text().startswith("method,scenario,n,ADE,FDE,DE@1s")


@pytest.mark.parametrize("lit", [0.02, 0.3])  # the lit-pixel first convolution, the dense one
def test_inference_paths_equal_the_training_modules(rng, lit):
    """
    The prepared inference model gives the numbers of nn.GRU and nn.BatchNorm2d.

    Its compiled encoder and decoder loops and its BatchNorm folded into the next layer are
    checked with non-trivial running statistics.
    """
    from recog_ros.model import gru_kernels
    config = ModelConfig(variant="GH", th=5, tf=12)
    model = ReCoG(config).eval()
    generator = torch.Generator().manual_seed(0)
    for bn in (m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        size = bn.num_features
        bn.running_mean.copy_(torch.randn(size, generator=generator))
        bn.running_var.copy_(torch.rand(size, generator=generator) + 0.5)
        with torch.no_grad():
            bn.weight.copy_(torch.randn(size, generator=generator))
            bn.bias.copy_(torch.randn(size, generator=generator))
    graph = random_batch(config, rng)
    graph.patches = (torch.rand(graph.patches.shape, generator=generator) < lit).float()
    prepared = InferenceModel(model)
    assert prepared.gru_kernels == gru_kernels.AVAILABLE and prepared.folded_map
    fast = prepared(graph)
    with torch.no_grad():
        reference = model(graph)                 # nn.GRU and nn.BatchNorm2d modules
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
    # weights changed later (in place, or a parameter replaced) are followed by a new preparation
    with torch.no_grad():
        model.decoder.weight_hh_l1.mul_(1.5)
        model.encoder.bias_hh_l0.add_(0.3)
        model.map_encoder.conv[5].running_var.mul_(2.0)
        conv = model.map_encoder.conv[3]
        conv.weight = torch.nn.Parameter(conv.weight * 3.0)
        changed_reference = model(graph)
    changed = InferenceModel(model)(graph)
    assert (changed - fast).abs().max() > 1e-3  # far beyond the 1e-5 the paths agree to
    torch.testing.assert_close(changed, changed_reference, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("variant", ["GR", "GH"])
@pytest.mark.skipif(not STAR_ATTENTION,
                    reason="RECOG_ROS_GRAPH_LAYERS=pyg turns the star attention off")
def test_star_attention_equals_the_two_gat_layers(rng, variant):
    """The inference model's graph part gives PyG's GATConv numbers on ReCoG's star graphs."""
    from recog_ros.model import star_kernels
    from recog_ros.model.inference import star_attention, star_attention_applies
    config = ModelConfig(variant=variant, th=4, tf=3)
    model = ReCoG(config).eval()
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():  # sharp attention, biases away from zero: every term shows
        for conv in (model.gnn1, model.gnn2):
            conv.att_src.copy_(torch.randn(conv.att_src.shape, generator=generator) * 3)
            conv.att_dst.copy_(torch.randn(conv.att_dst.shape, generator=generator) * 3)
            conv.bias.copy_(torch.randn(conv.bias.shape, generator=generator))
    counts = (0, 1, 5, 0, 12, 2)
    graph = random_batch(config, rng, counts)
    features = torch.randn(graph.histories.shape[0], config.feature, generator=generator)
    map_features = (torch.randn(len(counts), config.feature, generator=generator)
                    if variant == "GH" else None)
    with torch.no_grad():
        x = graph.x_template.clone()
        x[graph.vehicle_node, :-2] = features
        if map_features is not None:
            x[graph.map_node, :-2] = map_features
        h = model.act(model.gnn1(x, graph.edge_index))
        reference = model.act(model.gnn2(h, graph.edge_index))[graph.target_node]
        got = star_attention(model.gnn1, model.gnn2, graph, features, map_features, 0.1)
    assert star_attention_applies(model)
    torch.testing.assert_close(got, reference, rtol=1e-5, atol=1e-5)
    if star_kernels.AVAILABLE:  # the whole graph part in one compiled call, FC3 and r1 included
        compiled = star_kernels.graph_part(
            star_kernels.prepare(model, 0.1), features.numpy(),
            None if map_features is None else map_features.numpy(),
            graph.target_vehicle.numpy(), graph.neighbour_counts.numpy())
        with torch.no_grad():
            torch.testing.assert_close(torch.from_numpy(compiled),
                                       model.interact(graph, features, map_features),
                                       rtol=1e-5, atol=1e-5)
    assert not star_attention_applies(ReCoG(ModelConfig(variant=variant, gnn="gcn")))
    assert not star_attention_applies(ReCoG(ModelConfig(variant=variant, gat_heads=2)))


def test_training_under_torchrun_uses_distributed_data_parallel(toy_root, tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path
    samples = build_samples(toy_root, None, th=10, tf=10, stride_s=0.2, progress=False)
    samples.save(tmp_path / "cache")
    torchrun = Path(sys.executable).parent / "torchrun"
    result = subprocess.run([str(torchrun), "--nproc_per_node", "2", "-m", "recog_ros.tools.cli",
                             "train", "--data", str(tmp_path / "cache"),
                             "--val", str(tmp_path / "cache"), "--epochs", "2",
                             "--batch-size", "8", "--out", str(tmp_path / "ddp.pt")],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    # rank 0 only
    (line,) = [text for text in result.stdout.splitlines() if text.startswith('{"checkpoint"')]
    summary = json.loads(line)
    _, payload = load_checkpoint(tmp_path / "ddp.pt")
    assert payload["data_summary"]["world_size"] == 2 and summary["best_val_ade"] < 10


@pytest.mark.parametrize("variant", ["GR", "GH"])
def test_the_star_graph_gives_the_batch_s_paths(rng, variant):
    """Where the graph part runs compiled, the node's lean StarGraph gives the same paths."""
    from recog_ros.model.graph import interleave_vehicle_rows, star_graph
    config = ModelConfig(variant=variant, th=4, tf=3)
    runner = InferenceModel(ReCoG(config).eval())
    if not runner.reads_star_graph:
        pytest.skip("the graph part does not run compiled here (no Numba)")
    counts = np.array([0, 1, 5, 0, 12, 2])
    target = rng.normal(size=(len(counts), config.th, 5)).astype(np.float32)
    neighbours = rng.normal(size=(counts.sum(), config.th, 5)).astype(np.float32)
    patches = (rng.uniform(size=(len(counts), 160, 160)) < 0.03).astype(np.float32)
    patches = patches if variant == "GH" else None
    batch = build_graph_batch(config, target, neighbours, counts, patches)
    rows = interleave_vehicle_rows(target, neighbours, counts, 4)
    torch.testing.assert_close(runner(star_graph(config, rows, counts, patches)), runner(batch),
                               rtol=0, atol=0)
