"""
Tiny INTERACTION-format scenes specified by hand, for the tests.

A 200 m straight two-lane road along +x (curbstones at y = +-3.5, a dashed line_thin at y = 0,
a stop line at x = 50) with cars driving at constant acceleration and one pedestrian.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from recog_ros.data.interaction.lanelet_map import Lanelet, LaneletMap, MapWay, write_lanelet_map
from recog_ros.data.interaction.tracks import CAR, PEDESTRIAN, tracks_from_arrays, write_track_csv


def toy_map() -> LaneletMap:
    xs = np.linspace(-100.0, 100.0, 21)
    line = lambda y: np.stack([xs, np.full_like(xs, y)], 1)  # noqa: E731
    ways = [MapWay(1001, "curbstone", "high", line(3.5)),
            MapWay(1002, "line_thin", "dashed", line(0.0)),
            MapWay(1003, "curbstone", "high", line(-3.5)),
            MapWay(1004, "stop_line", "", np.array([[50.0, -3.5], [50.0, 0.0]])),
            MapWay(1005, "virtual", "", np.array([[0.0, -3.5], [0.0, 3.5]]))]
    lanelets = [Lanelet(2001, left=1002, right=1003), Lanelet(2002, left=1001, right=1002)]
    return LaneletMap("toy", ways, lanelets)


def toy_tracks(case_id: int = -1, frames: int = 80):
    """Three cars and one pedestrian; every value is a closed-form function of time."""
    rows = {k: [] for k in ("case_id", "track_id", "frame_id", "timestamp_ms", "agent_type", "x",
                            "y", "vx", "vy", "psi", "length", "width")}
    specs = [  # track, agent, first frame, x0, y0, speed, accel, heading
        (1, CAR, 1, -80.0, -1.75, 10.0, 0.5, 0.0),
        (2, CAR, 5, -60.0, -1.75, 8.0, -0.3, 0.0),
        (3, CAR, 1, 80.0, 1.75, 9.0, 0.0, np.pi),
        (-1, PEDESTRIAN, 10, 40.0, -6.0, 1.2, 0.0, np.pi / 2),
    ]
    for track, agent, first, x0, y0, v0, a, heading in specs:
        for frame in range(first, frames + 1):
            t = (frame - first) * 0.1
            s, v = v0 * t + 0.5 * a * t * t, v0 + a * t
            rows["case_id"].append(case_id)
            rows["track_id"].append(track)
            rows["frame_id"].append(frame)
            rows["timestamp_ms"].append(frame * 100)
            rows["agent_type"].append(agent)
            rows["x"].append(x0 + s * np.cos(heading))
            rows["y"].append(y0 + s * np.sin(heading))
            rows["vx"].append(v * np.cos(heading))
            rows["vy"].append(v * np.sin(heading))
            rows["psi"].append(np.nan if agent == PEDESTRIAN else heading)
            rows["length"].append(np.nan if agent == PEDESTRIAN else 4.5)
            rows["width"].append(np.nan if agent == PEDESTRIAN else 1.8)
    arrays = {k: np.asarray(v) for k, v in rows.items()}
    arrays["psi"] = np.where(np.isfinite(arrays["psi"]),
                             (arrays["psi"] + np.pi) % (2 * np.pi) - np.pi, np.nan)
    return tracks_from_arrays("toy", **arrays)


def write_toy_root(root: Path, layout: str = "v1.x") -> Path:
    write_lanelet_map(toy_map(), root / "maps" / "toy_road.osm")
    if layout == "v1.x":
        write_track_csv(toy_tracks(),
                        root / "recorded_trackfiles" / "toy_road" / "vehicle_tracks_000.csv")
    else:
        from recog_ros.data.interaction.tracks import Tracks
        parts = [toy_tracks(case_id=c, frames=40) for c in (1, 2)]
        merged = Tracks(source="toy", **{k: np.concatenate([getattr(p, k) for p in parts])
                                         for k in Tracks.ARRAYS})
        write_track_csv(merged, root / "train" / "toy_road_train.csv", with_case_id=True)
    return root


def random_graph_batch(config, rng, counts=(0, 2, 3)):
    """Build a batch of random graphs: ``counts`` neighbours per target, dense random patches."""
    from recog_ros.model.graph import build_graph_batch
    b = len(counts)
    target = rng.normal(size=(b, config.th, 5)).astype(np.float32)
    neighbours = rng.normal(size=(sum(counts), config.th, 5)).astype(np.float32)
    patches = rng.uniform(size=(b, 160, 160)).astype(np.float32)
    return build_graph_batch(config, target, neighbours, np.array(counts), patches)
