"""
Tick timing: the node's own code path on the bench's load, variants taking turns tick by tick.

Each tick feeds every vehicle's observation through ``Predictor.observe`` (what the Odometry
callback does), runs ``Predictor.tick`` (with the node's inference threads) and encodes the
``~/predictions`` and ``~/predictions/modes`` messages the node publishes; the latency is up to
the encoded messages. The scoring of earlier predictions (``Predictor.score_pending``), which the
node runs once the messages are out, is timed on its own (``score``). The same ticks can also
run through a per-target (unbatched) implementation, to show what batching buys.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
import resource
import time
from typing import Callable

from msg_adapters.modes import encode_bounded_modes_cdr
from msg_adapters.trajectory import encode_predictions_cdr
import numpy as np
import torch

from .scene import tiled_vehicles
from ...accel.predict import predict
from ...common.frames import STEP_NS, target_heading, to_local
from ...data.raster import MapRaster
from ...learning.samples import build_recording_samples, SampleSet
from ...model.graph import build_graph_batch
from ...predictor.core import Predictor
from ...predictor.factory import start_predictor
from ...predictor.forward import SHARD_STAGES
from ...predictor.parameters import Settings


@dataclass(frozen=True)
class Variant:
    """
    One way of running the tick.

    Inference threads, torch's intra-op threads, and the inference engine (``accel.engines``).
    """

    inference_threads: int
    torch_threads: int
    engine: str = "auto"
    model: object = None  # another checkpoint's model than the bench's (``--compare-modes``)
    settings: tuple = ()  # node parameters other than the bench's, as (name, value) pairs
    # a learnt model live: the model the site started from predicts in the shadow
    # (``predictor.shadow.SwapWatch``), a second runner of the same network
    start_shadow: bool = False


def naive_tick(predictor: Predictor, now_ns: int) -> None:
    """Predict one target at a time, as batching replaces."""
    from scipy.spatial import cKDTree
    b = predictor.buffers
    slots = b.active()
    th = predictor.config.th
    grid = now_ns - np.arange(th - 1, -1, -1, dtype=np.int64) * STEP_NS
    history, valid = b.resample(slots, grid)
    current = history[:, -1]
    tree = cKDTree(current[:, :2])
    for i in range(len(slots)):
        heading = target_heading(current[i:i + 1, 2], current[i:i + 1, 3], current[i:i + 1, 4])
        hits = tree.query_ball_point(current[i, :2], predictor.neighbour_radius_m)
        neighbours = [j for j in hits if j != i]
        origin = current[i:i + 1, :2]
        target = to_local(history[i:i + 1], origin, heading)
        nbr = to_local(history[neighbours], np.repeat(origin, len(neighbours), 0),
                       np.repeat(heading, len(neighbours)))
        patch = predictor.raster.crops(origin[:, 0], origin[:, 1], heading)
        graph = build_graph_batch(predictor.config, target.astype(np.float32),
                                  nbr.astype(np.float32), np.array([len(neighbours)]), patch)
        predictor.models.main(graph)


def _predictors(model, raster, device: str, variants: list[Variant]) -> list[Predictor]:
    """Start one predictor per variant, as the node starts it (without the guard)."""
    out = []
    th = model.config.th
    for variant in variants:
        torch.set_num_threads(variant.torch_threads)
        values = {"min_history_steps": th, "device": device, "model_guard": False,
                  "inference_threads": variant.inference_threads, "no_map_checkpoint": "none",
                  "model_choice": False, **dict(variant.settings)}  # the variant's win
        settings = Settings(**values)
        predictor = start_predictor(settings, raster, variant.model or model, variant.engine,
                                    configure_threads=False).predictor
        if variant.start_shadow:
            models = predictor.models
            models.set_start(models.prepare(copy.deepcopy(variant.model or model)))
        out.append(predictor)
    return out


def _one_tick(predictor: Predictor, labels: list[str], states: np.ndarray, stamp: int):
    """Feed one frame and tick: (the frame's result, observe ms, score ms)."""
    t0 = time.perf_counter()
    for v, label in enumerate(labels):  # the Odometry callback's work, minus message parsing
        predictor.observe(label, "car", stamp, *states[v])
    observe_ms = (time.perf_counter() - t0) * 1e3
    # this frame's update, after any the warm-up left waiting (the node ticks all)
    result, score_ms = None, 0.0
    while (newest := predictor.tick()) is not None:
        result = newest
        # what the node does once the message is out (not part of the latency)
        t2 = time.perf_counter()
        predictor.score_pending()
        score_ms = (time.perf_counter() - t2) * 1e3
    return result, observe_ms, score_ms


def _timed(result, stamp: int, observe_ms: float, score_ms: float,
           s: Settings) -> tuple[float, dict]:
    """Encode the tick's messages as the node does: (latency ms up to them, its breakdown)."""
    t1 = time.perf_counter()
    encode_predictions_cdr(stamp, "map", result.labels, result.paths, result.yaws,
                           result.velocities)
    modes_bytes = len(encode_bounded_modes_cdr(
        stamp, "map", result.modes, result.mode_probabilities, result.mode_counts, s.modes_max,
        s.modes_probability_floor, s.modes_point_stride))
    message_ms = (time.perf_counter() - t1) * 1e3
    timings = result.timings_ms
    return timings["total_ms"] + message_ms, {
        "modes_message_bytes": modes_bytes, "observe_ms": observe_ms,
        "buffers_ms": timings.get("buffers_ms", 0.0),
        "graph_ms": timings.get("graph_ms", 0.0), "map_ms": timings.get("map_ms", 0.0),
        "forward_ms": timings.get("forward_ms", 0.0),
        "message_ms": message_ms + timings.get("output_ms", 0.0), "score_ms": score_ms,
        **{f"forward_{name}": timings.get(f"forward_{name}", 0.0) for name in SHARD_STAGES}}


def _row(vehicles: int, latencies: list[float], parts: list[dict], predictor: Predictor,
         naive: list[float]) -> dict:
    """One variant's row: percentiles (the first tick warms caches), breakdown medians."""
    lat = np.array(latencies[1:] if len(latencies) > 1 else latencies)
    steady = parts[1:] or parts
    p95 = float(np.percentile(lat, 95))
    naive_p95 = float(np.percentile(naive, 95)) if naive else float("nan")
    return {"vehicles": vehicles, "ticks": len(lat),
            "p50_ms": round(float(np.percentile(lat, 50)), 2),
            "p95_ms": round(p95, 2), "p99_ms": round(float(np.percentile(lat, 99)), 2),
            # None, not NaN: valid JSON
            "naive_p95_ms": round(naive_p95, 2) if naive else None,
            "speedup_p95": round(naive_p95 / p95, 1) if naive else None,
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "engine": predictor.models.main.engine,
            # the last tick's shards: (targets, vehicle rows) each
            "shards": [list(shard) for shard in predictor.sharded.last_shards],
            # the largest ~/predictions/modes message, as the node's defaults bound it
            "modes_message_bytes": int(max(p["modes_message_bytes"] for p in steady)),
            "breakdown_ms": {key: round(float(np.median([p[key] for p in steady])), 2)
                             for key in parts[0] if key != "modes_message_bytes"}}


def bench_ticks(model, tracks, lanelet_map, vehicles: int, ticks: int, device: str,
                naive_ticks: int, variants: list[Variant], seed: int = 0,
                before_turn: Callable[[int], None] = lambda variant: None) -> list[dict]:
    """
    Measure the tick latency of each variant on the same scene.

    The variants take turns tick by tick, so a slow phase of a shared host hits all of them
    alike; the per-target implementation runs ``naive_ticks`` times after them with the first
    variant's settings. ``before_turn`` is called with a variant's index before its tick (the
    adaptation pass stops and continues the training worker there).
    """
    th = model.config.th
    states, labels, raster = tiled_vehicles(tracks, lanelet_map, vehicles, th + ticks,
                                            np.random.default_rng(seed))
    predictors = _predictors(model, raster, device, variants)
    latencies = [[] for _ in variants]
    parts = [[] for _ in variants]
    try:
        for k in range(th + ticks):
            stamp = (k + 1) * STEP_NS
            for i, (variant, predictor) in enumerate(zip(variants, predictors)):
                torch.set_num_threads(variant.torch_threads)
                before_turn(i)
                result, observe_ms, score_ms = _one_tick(predictor, labels, states[k], stamp)
                if k < th - 1 or result is None:
                    continue
                latency, breakdown = _timed(result, stamp, observe_ms, score_ms,
                                            predictor.settings)
                latencies[i].append(latency)
                parts[i].append(breakdown)
                assert len(result.labels) == vehicles and not result.fallback.any()
    finally:
        for predictor in predictors:
            predictor.close()
        torch.set_num_threads(variants[0].torch_threads)
    naive = []
    for _ in range(naive_ticks):  # one target at a time: the buffers, not the threads
        t0 = time.perf_counter()
        naive_tick(predictors[0], stamp)
        naive.append((time.perf_counter() - t0) * 1e3)
    return [_row(vehicles, lat, part, predictor, naive)
            for lat, part, predictor in zip(latencies, parts, predictors)]


def latency_summary(row: dict) -> dict:
    """Pick the percentiles and forward time of one variant's row, as the compared tables show."""
    return {**{k: row[k] for k in ("p50_ms", "p95_ms", "p99_ms", "modes_message_bytes")},
            "forward_ms": row["breakdown_ms"]["forward_ms"]}


def eval_throughput(model, tracks, lanelet_map, device: str) -> float:
    """Measure samples per second of offline prediction (``accel.predict``) on the scene."""
    part = build_recording_samples(tracks, model.config.th, model.config.tf, stride_frames=10)
    samples = SampleSet.from_arrays(part, ["bench"], [MapRaster.from_lanelet_map(lanelet_map)])
    predict(model, samples.subset(np.arange(min(64, len(samples)))), device=device)  # warm up
    t0 = time.perf_counter()
    predict(model, samples, device=device)
    return len(samples) / (time.perf_counter() - t0)
