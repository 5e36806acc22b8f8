"""PNG figures: a scene (map raster with tracks) and predictions over the map."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .interaction.tracks import Tracks
from .raster import MapRaster


def _figure(size=(8, 8)):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt, plt.figure(figsize=size, dpi=110)


def draw_raster(ax, raster: MapRaster) -> None:
    extent = (raster.x_min, raster.x_min + raster.image.shape[1] * raster.resolution,
              raster.y_min, raster.y_max)
    ax.imshow(raster.image, cmap="gray_r", vmin=0, vmax=1.6, extent=extent, interpolation="nearest")


def plot_scene(tracks: Tracks, raster: MapRaster, out: str | Path, title: str = "",
               max_tracks: int = 60) -> Path:
    """Map raster with the tracks overlaid, one colour per track, start marked."""
    plt, fig = _figure()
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
