"""Samples, training and evaluation."""
from __future__ import annotations


import numpy as np
import pytest
from recog_ros.common.frames import constant_velocity
from recog_ros.data.interaction.tracks import Tracks
from recog_ros.learning.evaluate import (displacement_metrics, evaluate,
                                         write_tables)
from recog_ros.learning.samples import build_recording_samples, build_samples
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.loss import multimodal_loss
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import toy_tracks
import torch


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
    from recog_ros.learning.batches import make_batch
    torch.manual_seed(0)
    config = ModelConfig(variant="GH", th=10, tf=10)
    model = ReCoG(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    index = np.arange(len(samples))
    graph, future = make_batch(samples, index, config)
    model.eval()
    with torch.no_grad():
        first = multimodal_loss(*model(graph), future).item()
    model.train()
    for _ in range(300):
        loss = multimodal_loss(*model(graph), future)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        last = multimodal_loss(*model(graph), future).item()
    assert last < first / 10


def test_training_augmentations_make_lone_and_standing_cars(toy_root):
    from recog_ros.learning.batches import make_batch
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


def test_the_cruise_augmentation_makes_lone_cars_keep_their_speed_on_a_straight_road(toy_root):
    from recog_ros.learning.batches import make_batch, straight_road_patch
    samples = build_samples(toy_root, None, th=10, tf=10, stride_s=0.5, progress=False)
    config = ModelConfig(variant="GH", th=10, tf=10)
    index = np.arange(len(samples))
    graph, future = make_batch(samples, index, config, rng=np.random.default_rng(0),
                               cruise_share=1.0)
    history = graph.histories[graph.target_vehicle].numpy()
    speed = history[:, -1, 2]
    assert graph.num_nodes == 2 * len(index)  # each target alone with its map node
    assert ((2.0 <= speed) & (speed <= 16.0)).all() and np.allclose(history[..., 1:2], 0)
    np.testing.assert_allclose(future.numpy()[:, :, 0], speed[:, None] * 0.1 * np.arange(1, 11),
                               atol=1e-5)  # at that speed along its lane, all 1 s
    np.testing.assert_allclose(history[:, :, 0], speed[:, None] * 0.1 * np.arange(-9, 1),
                               atol=1e-5)
    assert (graph.patches.numpy() == straight_road_patch()).all()


def test_metrics_and_table_layout(toy_root, tmp_path):
    future = np.zeros((2, 50, 2), np.float32)
    prediction = future.copy()
    prediction[:, :, 0] = 3.0
    prediction[:, :, 1] = 4.0
    metrics = displacement_metrics(prediction, future)
    assert metrics["ADE"] == pytest.approx(5.0) and metrics["DE@5s"] == pytest.approx(5.0)
    history = np.zeros((1, 3, 5), np.float32)
    history[0, -1, 2:4] = (2.0, -1.0)
    cv = constant_velocity(history[:, -1, :2], history[:, -1, 2:4], 10)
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


def train_under_torchrun(toy_root, tmp_path, *flags: str) -> dict:
    """Run ``recog train`` on the toy road under ``torchrun`` (2 ranks); return rank 0's line."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    samples = build_samples(toy_root, None, th=10, tf=10, stride_s=0.2, progress=False)
    samples.save(tmp_path / "cache")
    torchrun = Path(sys.executable).parent / "torchrun"
    result = subprocess.run([str(torchrun), "--nproc_per_node", "2", "-m", "recog_ros.tools.cli",
                             "train", "--data", str(tmp_path / "cache"),
                             "--val", str(tmp_path / "cache"), "--batch-size", "8", *flags],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    # rank 0 only
    (line,) = [text for text in result.stdout.splitlines() if text.startswith('{"checkpoint"')]
    return json.loads(line)


def test_training_under_torchrun_uses_distributed_data_parallel(toy_root, tmp_path):
    summary = train_under_torchrun(toy_root, tmp_path, "--epochs", "2",
                                   "--out", str(tmp_path / "ddp.pt"))
    _, payload = load_checkpoint(tmp_path / "ddp.pt")
    assert payload["data_summary"]["world_size"] == 2 and summary["best_val_ade"] < 10


def test_k_modes_train_in_stages_under_torchrun(toy_root, tmp_path):
    """Every stage runs on both ranks, each reading the checkpoint rank 0 wrote before it."""
    from recog_ros.learning.stages import MODE_STAGES, stage_path
    out = tmp_path / "ddp_k2.pt"
    summary = train_under_torchrun(toy_root, tmp_path, "--variant", "GR", "--modes", "2",
                                   "--epochs", "1", "--max-samples", "64", "--out", str(out))
    assert len(summary["stages"]) == 1 + len(MODE_STAGES)
    model, payload = load_checkpoint(out)
    assert model.config.modes == 2 and payload["data_summary"]["world_size"] == 2
    assert load_checkpoint(stage_path(out, "one_path"))[0].config.modes == 1
