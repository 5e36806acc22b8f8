"""PNG figures: a scene, predictions on training samples, a replay's predictions over the map."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..common.frames import PATCH_PX, RESOLUTION_M, STEP_NS
from ..data.interaction.tracks import Tracks
from ..data.raster import MapRaster


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure(size=(8, 8)):
    plt = pyplot()
    return plt, plt.figure(figsize=size, dpi=110)


def draw_raster(ax, raster: MapRaster) -> None:
    extent = (raster.x_min, raster.x_min + raster.image.shape[1] * raster.resolution,
              raster.y_min, raster.y_max)
    ax.imshow(raster.image, cmap="gray_r", vmin=0, vmax=1.6, extent=extent,
              interpolation="nearest")


def plot_scene(tracks: Tracks, raster: MapRaster, out: str | Path, title: str = "",
               max_tracks: int = 60) -> Path:
    """Map raster with the tracks overlaid, one colour per track, start marked."""
    plt, fig = figure()
    ax = fig.add_subplot(111)
    draw_raster(ax, raster)
    ids = np.unique(tracks.track_id)[:max_tracks]
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(ids), 1)))
    for colour, track in zip(colours, ids):
        rows = tracks.track_id == track
        ax.plot(tracks.x[rows], tracks.y[rows], "-", color=colour, lw=1.2)
        ax.plot(tracks.x[rows][0], tracks.y[rows][0], "o", color=colour, ms=3)
    x0, y0, x1, y1 = tracks.x.min(), tracks.y.min(), tracks.x.max(), tracks.y.max()
    pad = 10.0
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or Path(tracks.source).parent.name)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_predictions(data: Path, checkpoint: Path | None, out: Path, count: int = 6) -> Path:
    """Predictions (model and CV) and ground truth over the local map of a few samples."""
    from ..learning.evaluate import sample_cv
    from ..learning.samples import SampleSet
    from ..accel.predict import predict
    from ..model.checkpoint import load_checkpoint
    plt = pyplot()

    samples = SampleSet.load(data)
    model, _ = load_checkpoint(checkpoint)
    index = np.linspace(0, len(samples) - 1, min(count, len(samples))).astype(int)
    chosen = samples.subset(index)
    prediction = predict(model, chosen)
    cv = sample_cv(chosen)
    crops = chosen.map_crops(np.arange(len(chosen)))
    cols = min(3, len(index))
    rows = int(np.ceil(len(index) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), dpi=100, squeeze=False)
    half = PATCH_PX * RESOLUTION_M / 2
    for k, ax in enumerate(axes.ravel()):
        if k >= len(index):
            ax.axis("off")
            continue
        ax.imshow(crops[k], cmap="gray_r", vmin=0, vmax=1.6, extent=(-half, half, -half, half))
        hist = chosen.target_hist[k]
        ax.plot(hist[:, 0], hist[:, 1], "k-", lw=2, label="history")
        ax.plot(chosen.future[k, :, 0], chosen.future[k, :, 1], "g-", lw=2, label="ground truth")
        ax.plot(prediction[k, :, 0], prediction[k, :, 1], "r--", lw=2, label=model.config.variant)
        ax.plot(cv[k, :, 0], cv[k, :, 1], "b:", lw=1.5, label="CV")
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_title(f"{chosen.scenarios[chosen.scenario_index[k]]} #{chosen.track_id[k]}",
                     fontsize=8)
        if k == 0:
            ax.legend(fontsize=7, loc="lower left")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_learning_curve(summaries: list[Path], out: Path) -> Path:
    """
    Realized ADE by minute of ``recog demo`` runs (their ``summary.json``), and CV's.

    Each run is a line; constant velocity on the same predictions is drawn dotted once, from
    the first run (the same replay gives the same objects to predict).
    """
    import json
    plt, fig = figure((8, 4.5))
    ax = fig.add_subplot(111)
    for k, path in enumerate(summaries):
        summary = json.loads(Path(path).read_text())
        parts = summary.get("realized_by_minute") or summary["realized_by_third"]
        minutes = [p["from_s"] / 60 for p in parts]
        label = Path(path).parent.name
        ax.plot(minutes, [p["ade_m"] for p in parts], "-o", ms=3, label=label)
        if k == 0:
            ax.plot(minutes, [p["cv_ade_m"] for p in parts], "k:", label="constant velocity")
    ax.set_xlabel("minute of the replay")
    ax.set_ylabel("realized ADE over 5 s (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_replay_predictions(bag: Path, records: dict, out: Path, ticks: int = 4) -> Path:
    """Four ticks of a replay: past (black), the bag's future (green), predictions (red)."""
    from ..data.bag import read_bag
    tracks, raster = read_bag(bag)
    plt, fig = figure((12, 12))
    end_ns = int(tracks.timestamp_ms.max()) * 1_000_000
    # ticks whose whole predicted horizon lies inside the bag, so the truth can be drawn
    busy = [p for p in records["predictions"]
            if len(p[1]) and p[0] + (p[2].shape[1] - 1) * STEP_NS <= end_ns]
    chosen = [busy[int(i)] for i in np.linspace(len(busy) // 4, len(busy) - 1,
                                                min(ticks, len(busy)))] if busy else []
    for k, (stamp, labels, paths) in enumerate(chosen):
        ax = fig.add_subplot(2, 2, k + 1)
        draw_raster(ax, raster)
        frame_ms = int(round(stamp / 1e6))
        for i, label in enumerate(labels):
            track = int(label.rpartition("/")[2])
            rows = tracks.track_id == track
            t = tracks.timestamp_ms
            future = rows & (t > frame_ms) & (t <= frame_ms + 5000)
            past = rows & (t <= frame_ms) & (t > frame_ms - 3000)
            ax.plot(tracks.x[past], tracks.y[past], "k-", lw=1.5)
            ax.plot(tracks.x[future], tracks.y[future], "g-", lw=1.5)
            ax.plot(paths[i, :, 0], paths[i, :, 1], "r--", lw=1.5)
        xy = np.concatenate([p for p in paths]) if len(labels) else np.zeros((1, 2))
        ax.set_xlim(xy[:, 0].min() - 15, xy[:, 0].max() + 15)
        ax.set_ylim(xy[:, 1].min() - 15, xy[:, 1].max() + 15)
        ax.set_aspect("equal")
        ax.set_title(f"t = {stamp / 1e9:.1f} s: {len(labels)} targets (black past, green truth, "
                     "red ReCoG)", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
