"""Soak: the bundled bag looped through the node's tick path; memory and tick time stay flat."""
from __future__ import annotations

from pathlib import Path
import resource
import time

import numpy as np
from recog_ros.data.bag import read_bag
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor

BAG = Path(__file__).parents[1] / "bags" / "sumo_intersection_s100"


def rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * resource.getpagesize() / 2**20


def test_looped_bag_shows_no_growth():
    tracks, raster = read_bag(BAG)
    predictor = Predictor(ReCoG(ModelConfig(th=10, tf=10)), raster, min_history_steps=5)
    frames = np.unique(tracks.timestamp_ms)
    order = np.argsort(tracks.timestamp_ms, kind="stable")
    bounds = np.searchsorted(tracks.timestamp_ms[order], frames)
    bounds = np.append(bounds, len(order))
    labels = [tracks.label(i) for i in range(len(tracks))]
    loops = []
    # 3 x 90 s of sim time; stamps restart each loop like `ros2 bag play --loop`
    for loop in range(3):
        started, tick_ms, held = time.perf_counter(), [], []
        for k, frame in enumerate(frames):
            for i in order[bounds[k]:bounds[k + 1]]:
                predictor.observe(labels[i], "car", int(frame) * 1_000_000, tracks.x[i],
                                  tracks.y[i], tracks.vx[i], tracks.vy[i], tracks.psi[i])
            result = predictor.tick()
            tick_ms.append(result.timings_ms.get("total_ms", 0.0))
            held.append(result.tracks_held)
        loops.append({"rss": rss_mb(), "tick_p50": float(np.median(tick_ms)), "held": max(held),
                      "pending": len(predictor.score.pending),
                      "slots": predictor.buffers.stamps.shape[0],
                      "seconds": time.perf_counter() - started})
    first, last = loops[1], loops[-1]  # loop 0 warms caches and allocators
    assert last["rss"] - first["rss"] < 20.0, loops
    assert last["tick_p50"] < 1.5 * first["tick_p50"] + 1.0, loops
    assert last["slots"] == first["slots"] and last["held"] == first["held"], loops
    assert last["pending"] <= predictor.config.tf + 2, loops
