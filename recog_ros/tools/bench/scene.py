"""
The bench's load: a SUMO roundabout simulated on the spot, tiled until N vehicles drive at once.

Copies of the scene lie 400 m apart, each vehicle a window of one of the scene's long tracks,
about 20 per copy, so neighbour counts stay those of real traffic.
"""
from __future__ import annotations

from pathlib import Path
import tempfile

import numpy as np

from ...data.interaction import InteractionRoot, read_lanelet_map
from ...data.interaction.lanelet_map import LaneletMap, MapWay
from ...data.raster import MapRaster

COPY_SPACING_M = 400.0
PER_COPY = 20


def bench_scene(seed: int = 11):
    """(tracks, lanelet map) of a three-minute roundabout scene simulated now."""
    from ...data.synth import generate_scene
    root = Path(tempfile.mkdtemp(prefix="recog_bench_"))
    info = generate_scene("roundabout", seed, 3.0, root)
    interaction = InteractionRoot(root)
    (_, tracks), = interaction.load(info["scenario"])
    return tracks, read_lanelet_map(interaction.map_path(info["scenario"]))


def tiled_vehicles(tracks, lanelet_map: LaneletMap, vehicles: int, frames: int, rng):
    """(frames, vehicles, 5) states and labels of `vehicles` windows of tracks, and the raster."""
    lengths = np.bincount(tracks.track_id)
    long_ids = np.flatnonzero(lengths >= frames)
    if long_ids.size == 0:
        raise RuntimeError("bench scene has no track long enough")
    copies = int(np.ceil(vehicles / PER_COPY))
    states = np.zeros((frames, vehicles, 5))
    for v in range(vehicles):
        track = rng.choice(long_ids)
        rows = np.flatnonzero(tracks.track_id == track)
        start = rng.integers(0, rows.size - frames + 1)
        pick = rows[start:start + frames]
        copy = v // PER_COPY
        states[:, v] = np.stack([tracks.x[pick] + copy * COPY_SPACING_M, tracks.y[pick],
                                 tracks.vx[pick], tracks.vy[pick], tracks.psi[pick]], 1)
    ways = [MapWay(w.id + 10**6 * c, w.type, w.subtype, w.points + (c * COPY_SPACING_M, 0.0))
            for c in range(copies) for w in lanelet_map.ways]
    raster = MapRaster.from_lanelet_map(LaneletMap("tiled", ways))
    return states, [f"car/{v}" for v in range(vehicles)], raster
