"""
``recog bench``: tick latency of the node's own code path under load, and eval throughput.

Scene: a SUMO roundabout scene simulated on the spot, tiled side by side (copies 400 m apart,
each with its own time offset) until N vehicles with full histories drive at once, about 20 per
copy, so neighbour counts stay realistic. Each tick feeds every vehicle's observation through
``Predictor.observe`` (what the Odometry callback does), runs ``Predictor.tick`` (with the node's
inference threads, ``--inference-threads``) and encodes the predictions message
(``encode_predictions_cdr``, what the node publishes); the latency is up to the encoded message.
The scoring of earlier predictions (``Predictor.score_pending``), which the node runs once the
message is out, is timed on its own (``score``). The same ticks also run through a per-target
(unbatched) implementation to show what batching buys.

After each row's ticks, and again after its compared passes, the bench times the tick's own GRU
products alone, with the last tick's shard shapes and counts on as many threads at once
(``accel.floor``): the floor no
implementation of this network goes below on this host in that stretch. Each row states p95
against that floor and, with ``--compare-reference``, against the eager reference of the same
checkpoint timed on the same ticks, interleaved; ``TARGETS`` are the ratios docs/benchmarks.md
holds the code to. ``--compare-modes`` times K-mode checkpoints on the same ticks, interleaved
with the main checkpoint, each publishing its ``~/predictions/modes`` message too
(``encode_modes_cdr``): a column per K.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
import json
import os
from pathlib import Path
import platform
import queue
import resource
import shutil
import signal
import tempfile
import time
from typing import Callable

from msg_adapters.modes import encode_modes_cdr
from msg_adapters.trajectory import encode_predictions_cdr
import numpy as np
import torch

from ..accel.floor import PARTS, ProductFloor
from ..accel.runner import PreparedModel
from ..common.errors import RecogError
from ..common.frames import STEP_NS, target_heading, to_local
from ..data.interaction import InteractionRoot, read_lanelet_map
from ..data.interaction.lanelet_map import LaneletMap, MapWay
from ..data.raster import MapRaster
from ..learning.samples import build_recording_samples, SampleSet
from ..learning.train import predict
from ..model.checkpoint import load_checkpoint, PACKAGED
from ..model.graph import build_graph_batch
from ..predictor.core import Predictor
from ..predictor.factory import start_predictor
from ..predictor.forward import SHARD_STAGES
from ..predictor.parameters import Settings
from ..predictor.runtime import configure_inference_threads
from ..ros.process import tune_allocator

COPY_SPACING_M = 400.0
PER_COPY = 20
#: instruction sets that decide which kernels and engines are fast (docs/benchmarks.md)
CPU_FEATURES = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16")
#: what docs/benchmarks.md holds the tick to, as ratios measured in one run: p95 at most this
#: many times the floor of the tick's own products, and at least this many times faster than
#: the eager reference's p95
TARGETS = {"p95_vs_floor": 1.3, "speedup_vs_reference": 3.0, "p95_training_vs_alone": 1.25,
           "p95_modes_vs_single": 1.5}


def cpu_description(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict:
    """
    Return the CPU's model name, core count and which of ``CPU_FEATURES`` it has.

    Hosts of the same nominal size differ by CPU generation (with and without AMX, say), and the
    tick's latency with them; the bench JSON records which one ran.
    """
    found = {}
    try:
        text = cpuinfo.read_text()
    except OSError:
        text = ""
    for line in text.splitlines():  # the first processor's entries
        key, _, value = (part.strip() for part in line.partition(":"))
        if key in ("model name", "flags"):
            found.setdefault(key, value)
    flags = set(found.get("flags", "").split())
    return {"cpu_model": found.get("model name") or platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "cpu_features": [f for f in CPU_FEATURES if f in flags]}


def _scene(seed: int = 11):
    from ..data.synth import generate_scene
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
        predictor.forward.runner(graph)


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
    rng = np.random.default_rng(seed)
    th = model.config.th
    states, labels, raster = tiled_vehicles(tracks, lanelet_map, vehicles, th + ticks, rng)
    predictors = []
    for variant in variants:
        torch.set_num_threads(variant.torch_threads)
        settings = Settings(min_history_steps=th, device=device, model_guard=False,
                            inference_threads=variant.inference_threads, no_map_checkpoint="none")
        predictors.append(start_predictor(settings, raster, variant.model or model,
                                          variant.engine, configure_threads=False).predictor)
    latencies = [[] for _ in variants]
    parts = [[] for _ in variants]
    try:
        for k in range(th + ticks):
            stamp = (k + 1) * STEP_NS
            for i, (variant, predictor) in enumerate(zip(variants, predictors)):
                torch.set_num_threads(variant.torch_threads)
                before_turn(i)
                t0 = time.perf_counter()
                # the Odometry callback's work, minus message parsing
                for v, label in enumerate(labels):
                    predictor.observe(label, "car", stamp, *states[k, v])
                observe_ms = (time.perf_counter() - t0) * 1e3
                # this frame's update, after any the warm-up left waiting (the node ticks all)
                result, score_ms = None, 0.0
                while (newest := predictor.tick(stamp)) is not None:
                    result = newest
                    # what the node does once the message is out (not part of the latency)
                    t2 = time.perf_counter()
                    predictor.score_pending()
                    score_ms = (time.perf_counter() - t2) * 1e3
                if k < th - 1 or result is None:
                    continue
                t1 = time.perf_counter()
                encode_predictions_cdr(stamp, "map", result.labels, result.paths, result.yaws,
                                       result.velocities)
                encode_modes_cdr(stamp, "map", *result.all_modes())
                message_ms = (time.perf_counter() - t1) * 1e3
                latencies[i].append(result.timings_ms["total_ms"] + message_ms)
                timings = result.timings_ms
                parts[i].append({"observe_ms": observe_ms,
                                 "buffers_ms": timings.get("buffers_ms", 0.0),
                                 "graph_ms": timings.get("graph_ms", 0.0),
                                 "map_ms": timings.get("map_ms", 0.0),
                                 "forward_ms": timings.get("forward_ms", 0.0),
                                 "message_ms": message_ms + timings.get("output_ms", 0.0),
                                 "score_ms": score_ms,
                                 **{f"forward_{name}": timings.get(f"forward_{name}", 0.0)
                                    for name in SHARD_STAGES}})
                assert len(result.labels) == vehicles and not result.fallback.any()
    finally:
        for predictor in predictors:
            predictor.close()
        torch.set_num_threads(variants[0].torch_threads)
    naive = []
    # one target at a time: needs the buffers, not the inference threads
    for _ in range(naive_ticks):
        t0 = time.perf_counter()
        naive_tick(predictors[0], stamp)
        naive.append((time.perf_counter() - t0) * 1e3)
    naive_p95 = float(np.percentile(naive, 95)) if naive else float("nan")
    rows = []
    peak_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for lat, part, predictor in zip(latencies, parts, predictors):
        lat = np.array(lat[1:] if len(lat) > 1 else lat)  # the first tick warms caches
        steady = part[1:] or part
        p95 = float(np.percentile(lat, 95))
        rows.append({"vehicles": vehicles, "ticks": len(lat),
                     "p50_ms": round(float(np.percentile(lat, 50)), 2),
                     "p95_ms": round(p95, 2), "p99_ms": round(float(np.percentile(lat, 99)), 2),
                     # None, not NaN: valid JSON
                     "naive_p95_ms": round(naive_p95, 2) if naive else None,
                     "speedup_p95": round(naive_p95 / p95, 1) if naive else None,
                     "peak_rss_mb": round(peak_rss_kb / 1024, 1),
                     "engine": predictor.forward.runner.engine,
                     # the last tick's shards: (targets, vehicle rows) each
                     "shards": [list(shard) for shard in predictor.forward.last_shards],
                     "breakdown_ms": {key: round(float(np.median([p[key] for p in steady])), 2)
                                      for key in part[0]}})
    return rows


def eval_throughput(model, tracks, lanelet_map, device: str) -> float:
    part = build_recording_samples(tracks, model.config.th, model.config.tf, stride_frames=10)
    samples = SampleSet.from_arrays(part, ["bench"], [MapRaster.from_lanelet_map(lanelet_map)])
    predict(model, samples.subset(np.arange(min(64, len(samples)))), device=device)  # warm up
    t0 = time.perf_counter()
    predict(model, samples, device=device)
    return len(samples) / (time.perf_counter() - t0)


def beyond_products(row: dict, stage_floors: dict[str, float]) -> dict[str, float]:
    """
    Milliseconds each stage of the tick spends beyond the GRU products it must run (medians).

    The encoder and decoder of shard 0 less their products' floor (``stage_floors``); the map
    encoder, graph part and shard inputs whole (they hold no GRU products); the rest of the
    forward pass (the other shards, the threads' hand-over); the stages outside it.
    """
    b = row["breakdown_ms"]
    beyond = {"buffers": b.get("buffers_ms", 0.0), "graph": b.get("graph_ms", 0.0),
              "map": b.get("map_ms", 0.0), "message": b.get("message_ms", 0.0)}
    shard = {name[:-3]: b.get(f"forward_{name}", 0.0) for name in SHARD_STAGES}
    if not any(shard.values()):  # a runner that does not time its stages
        return {**beyond, "forward": b.get("forward_ms", 0.0) - sum(stage_floors.values())}
    beyond.update({"encoder": shard["encoder"] - stage_floors.get("encoder", 0.0),
                   "decoder": shard["decoder"] - stage_floors.get("decoder", 0.0),
                   "map encoder": shard["map_encoder"], "graph part": shard["graph_part"],
                   "shard inputs": shard["shard_inputs"],
                   "forward, other shards and hand-over": b.get("forward_ms", 0.0)
                   - sum(shard.values())})
    return beyond


def add_ratios(row: dict, floors_ms: list[float], gflop: float | None,
               stage_floors: dict[str, float] | None = None) -> None:
    """
    Add the floor and the ratios of ``TARGETS`` to a row, and which stage costs a miss.

    ``floors_ms``: the floor measured beside the row (``accel.floor``), ``gflop`` its arithmetic,
    ``stage_floors`` the encoder's and the decoder's products alone.
    """
    stage_floors = stage_floors or {}
    row["stage_floors_ms"] = {k: round(v, 2) for k, v in stage_floors.items()}
    row["gru_gflop"] = None if gflop is None else round(gflop, 4)
    row["floor_runs_ms"] = [round(f, 2) for f in floors_ms]
    floor = round(float(np.mean(floors_ms)), 2) if floors_ms else None
    row["floor_ms"] = floor
    row["p95_vs_floor"] = None if floor is None else round(row["p95_ms"] / floor, 2)
    if "interleaved" in row:
        node, reference = row["interleaved"], row["reference"]
        node["p95_vs_floor"] = None if floor is None else round(node["p95_ms"] / floor, 2)
        row["speedup_vs_reference"] = round(reference["p95_ms"] / node["p95_ms"], 2)
    verdicts = []
    if floor is not None:
        ratio = row["p95_vs_floor"]
        limit = TARGETS["p95_vs_floor"]
        beyond = beyond_products(row, stage_floors or {"all": floor})
        row["beyond_products_ms"] = {k: round(v, 2) for k, v in beyond.items()}
        worst = max(beyond, key=beyond.get)
        verdicts.append(
            f"p95 {row['p95_ms']} ms = {ratio}x the floor {row['floor_ms']} ms (target <= "
            f"{limit}x): " + ("met" if ratio <= limit else
                              f"missed by {row['p95_ms'] - limit * floor:.2f} ms; the stage "
                              f"costing most beyond the products: {worst} "
                              f"{beyond[worst]:.2f} ms (median)"))
    if "speedup_vs_reference" in row:
        speedup, limit = row["speedup_vs_reference"], TARGETS["speedup_vs_reference"]
        node, reference = row["interleaved"], row["reference"]
        verdicts.append(
            f"{speedup}x faster than the eager reference at p95 (interleaved {node['p95_ms']} "
            f"vs {reference['p95_ms']} ms; target >= {limit}x): " + (
                "met" if speedup >= limit else
                f"missed: {limit}x needs p95 <= {reference['p95_ms'] / limit:.2f} ms, "
                f"{node['p95_ms'] - reference['p95_ms'] / limit:.2f} ms less; the forward pass "
                f"is {node['forward_ms']} of the {node['p50_ms']} ms p50"))
    row["verdicts"] = verdicts


def _latency_summary(row: dict) -> dict:
    """Pick the percentiles and forward time of one variant's row, as the compared tables show."""
    return {**{k: row[k] for k in ("p50_ms", "p95_ms", "p99_ms")},
            "forward_ms": row["breakdown_ms"]["forward_ms"]}


def modes_pass(row: dict, model, mode_models: dict, tracks, lanelet_map, ticks: int,
               device: str, node: Variant) -> None:
    """
    Time K-mode models on the row's ticks, taking turns with the bench's model: ``row["modes"]``.

    Each column states p95 against the bench's model's p95 in the same pass; ``TARGETS`` holds
    K-mode ticks to ``p95_modes_vs_single`` of it.
    """
    variants = [node] + [Variant(node.inference_threads, node.torch_threads, node.engine, other)
                         for other in mode_models.values()]
    compared = bench_ticks(model, tracks, lanelet_map, row["vehicles"], ticks, device, 0,
                           variants)
    single = compared[0]
    columns = {f"K={model.config.modes}": {**_latency_summary(single), "checkpoint": "bench's"}}
    limit = TARGETS["p95_modes_vs_single"]
    for (path, other), timed in zip(mode_models.items(), compared[1:]):
        ratio = round(timed["p95_ms"] / single["p95_ms"], 2)
        name = f"K={other.config.modes} {other.config.mode_decoder}"
        columns[name] = {**_latency_summary(timed), "checkpoint": path,
                         "p95_vs_single": ratio}
        row.setdefault("verdicts", []).append(
            f"{name} ({Path(path).name}): p95 {ratio}x the K={model.config.modes} tick's "
            f"({'met' if ratio <= limit else 'MISSED'}, limit {limit}x)")
    row["modes"] = columns


@contextmanager
def training_worker(checkpoint, tracks, lanelet_map, timeout_s: float = 300.0):
    """
    Run the node's adaptation worker, training round after round on the bench's scene.

    It is the worker the node starts (``learning.live``, lowest priority, one thread), given
    the scene's recording at once and no pause between rounds; this yields its process once
    its first round trains.
    """
    from ..learning import live
    folder = Path(tempfile.mkdtemp(prefix="recog_bench_adapt_"))
    setup = {"live": str(checkpoint or PACKAGED), "folder": str(folder), "cap_bytes": 256 << 20,
             "margin": live.MARGIN, "min_samples": 200, "new_samples": 0}
    process, inbox, outbox = live.start_worker(setup)
    try:
        inbox.put(("raster", MapRaster.from_lanelet_map(lanelet_map)))
        inbox.put(("rows", live.recording_rows(tracks)))
        deadline = time.monotonic() + timeout_s
        state = ""
        while state != "training":
            if time.monotonic() > deadline or not process.is_alive():
                raise RecogError(f"the adaptation worker did not start training "
                                 f"(state {state!r}, alive {process.is_alive()})")
            try:
                message = outbox.get(timeout=1.0)
            except queue.Empty:
                continue
            if message[0] == "status":
                state = message[1].get("state", "")
        yield process
    finally:
        if process.is_alive():
            os.kill(process.pid, signal.SIGCONT)
            process.terminate()
        process.join(timeout=10)
        shutil.rmtree(folder, ignore_errors=True)


def adaptation_pass(row: dict, model, checkpoint, tracks, lanelet_map, ticks: int, device: str,
                    node: Variant) -> None:
    """
    Time the node's ticks with the worker stopped and training, taking turns tick by tick.

    The worker is stopped (SIGSTOP) before each tick of the first turn and continued before
    each of the second, so both halves see the same host minute.
    """
    with training_worker(checkpoint, tracks, lanelet_map) as worker:
        def turn(index: int) -> None:
            os.kill(worker.pid, signal.SIGSTOP if index == 0 else signal.SIGCONT)

        alone, training = bench_ticks(model, tracks, lanelet_map, row["vehicles"], ticks,
                                      device, 0, [node, node], before_turn=turn)
    row["adaptation"] = {"alone": _latency_summary(alone),
                         "training": _latency_summary(training)}
    ratio = round(training["p95_ms"] / alone["p95_ms"], 3)
    limit = TARGETS["p95_training_vs_alone"]
    row["adaptation"]["p95_training_vs_alone"] = ratio
    row.setdefault("verdicts", []).append(
        f"p95 while the adaptation worker trains {ratio}x the p95 without it: "
        + ("met" if ratio <= limit else "missed") + f" (target {limit}x)")


def run_bench(vehicle_counts: list[int], ticks: int, device: str, checkpoint=None,
              naive_ticks: int = 3,
              json_path: Path | None = None, compare_reference: bool = False,
              inference_threads: int = 0, engine: str = "auto",
              compare_engines: tuple[str, ...] = (), adapt: bool = False,
              compare_modes: tuple[Path, ...] = ()) -> dict:
    """
    Time the node's tick (``engine``) alone, then, with ``compare_engines``, engines side by side.

    In the side-by-side pass the FP32 reference runs first; the engines take turns tick by tick.
    How close each engine's paths are to the reference is ``test/accel/test_engines.py``'s check.
    """
    allocator = tune_allocator()  # what the node does at start-up
    default_torch_threads = torch.get_num_threads()
    threads, threads_line = (configure_inference_threads(inference_threads) if device == "cpu"
                             else (1, "inference: one forward pass per tick on cuda"))
    node = Variant(threads, torch.get_num_threads(), engine)
    variants = [node]
    # what the inference work changed: a second pass, the variants taking turns
    if compare_reference:
        variants.append(Variant(threads, node.torch_threads,
                                "reference"))  # nn.GRU / BatchNorm2d
        if threads > 1:  # one forward pass of all targets at torch's default thread count
            variants.append(Variant(1, default_torch_threads, engine))
    side_by_side = [Variant(threads, node.torch_threads, "reference")] + [
        Variant(threads, node.torch_threads, name) for name in compare_engines
        if name != "reference"]
    try:
        model, _ = load_checkpoint(checkpoint, device)
        mode_models = {str(path): load_checkpoint(path, device)[0] for path in compare_modes}
        for path, other in mode_models.items():
            if (other.config.th, other.config.tf) != (model.config.th, model.config.tf):
                raise RecogError(f"--compare-modes {path}: Th={other.config.th}, "
                                 f"Tf={other.config.tf}; the bench's checkpoint has "
                                 f"Th={model.config.th}, Tf={model.config.tf}")
        tracks, lanelet_map = _scene()
        rows = []
        for n in vehicle_counts:
            row, = bench_ticks(model, tracks, lanelet_map, n, ticks, device, naive_ticks, [node])
            # the floor of the last tick's own products, timed after the row's ticks and again
            # after the compared passes (the host's speed drifts within minutes)
            floor = (ProductFloor(model, row["shards"])
                     if device == "cpu" and model.config.rnn == "gru" else None)
            floors = [floor.measure()] if floor is not None else []
            if len(variants) > 1:  # the node's way again, taking turns with the others
                compared = bench_ticks(model, tracks, lanelet_map, n, ticks, device, 0, variants)
                for name, other in zip(("interleaved", "reference", "one_forward"), compared):
                    row[name] = _latency_summary(other)
            if compare_engines:
                compared = bench_ticks(model, tracks, lanelet_map, n, ticks, device, 0,
                                       side_by_side)
                row["engines"] = {
                    variant.engine: {**_latency_summary(other), "ran": other["engine"]}
                    for variant, other in zip(side_by_side, compared)}
            stage_floors = {}
            if floor is not None:
                floors.append(floor.measure())
                stage_floors = {part: ProductFloor(model, row["shards"], part=part).measure()
                                for part in PARTS}
            add_ratios(row, floors, None if floor is None else floor.gflop, stage_floors)
            if adapt:
                adaptation_pass(row, model, checkpoint, tracks, lanelet_map, ticks, device, node)
            if mode_models:
                modes_pass(row, model, mode_models, tracks, lanelet_map, ticks, device, node)
            rows.append(row)
        # offline evaluation: one big batch at a time, every core
        torch.set_num_threads(default_torch_threads)
        result = {"ticks": rows,
                  "eval_samples_per_s": round(eval_throughput(model, tracks, lanelet_map, device),
                                              1),
                  "machine": {"cpu": platform.processor() or platform.machine(),
                              **cpu_description(),
                              "torch_threads": node.torch_threads,
                              "eval_torch_threads": default_torch_threads,
                              "inference_threads": threads,
                              "torch": torch.__version__, "device": device, "allocator": allocator,
                              "engine": rows[0]["engine"] if rows else engine,
                              "gru_kernels": PreparedModel(model).describe(),
                              "inference": threads_line,
                              "compared": ("interleaved tick by tick" if len(variants) > 1
                                           else None)}}
    finally:  # the node keeps its setting; a library caller gets torch back as it was
        torch.set_num_threads(default_torch_threads)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2) + "\n")
    return result


def format_table(result: dict) -> str:
    lines = ["| vehicles | p50 ms | p95 ms | p99 ms | unbatched p95 ms | speed-up | peak RSS MB | "
             "observe | buffers | graph | map | forward | message | score | floor ms | "
             "p95 / floor |", "|" + "---|" * 16]
    for r in result["ticks"]:
        b = r["breakdown_ms"]
        naive, speedup = ("-", "-") if r["speedup_p95"] is None else (r["naive_p95_ms"],
                                                                      f"{r['speedup_p95']}x")
        lines.append(f"| {r['vehicles']} | {r['p50_ms']} | {r['p95_ms']} | {r['p99_ms']} | "
                     f"{naive} | "
                     f"{speedup} | {r['peak_rss_mb']} | {b['observe_ms']} | {b['buffers_ms']} | "
                     f"{b['graph_ms']} | {b['map_ms']} | {b['forward_ms']} | {b['message_ms']} | "
                     f"{b['score_ms']} | {r.get('floor_ms') or '-'} | "
                     f"{r.get('p95_vs_floor') or '-'} |")
    if any("reference" in r for r in result["ticks"]):
        lines += ["",
                  "| vehicles | p50 ms | p95 ms | one forward p50 ms | one forward p95 ms | "
                  "reference p50 ms | "
                  "reference p95 ms | forward ms | one forward ms | reference forward ms |",
                  "|" + "---|" * 10]
        for r in (r for r in result["ticks"] if "reference" in r):
            node, ref, one = r["interleaved"], r["reference"], r.get("one_forward", {})
            lines.append(f"| {r['vehicles']} | {node['p50_ms']} | {node['p95_ms']} | "
                         f"{one.get('p50_ms', '-')} | "
                         f"{one.get('p95_ms', '-')} | {ref['p50_ms']} | {ref['p95_ms']} | "
                         f"{node['forward_ms']} | {one.get('forward_ms', '-')} | "
                         f"{ref['forward_ms']} |")
    if any("engines" in r for r in result["ticks"]):
        lines += ["", "| vehicles | engine | p50 ms | p95 ms | p99 ms | forward ms |",
                  "|" + "---|" * 6]
        for r in (r for r in result["ticks"] if "engines" in r):
            for name, e in r["engines"].items():
                ran = name if e["ran"] == name else f"{name} (ran {e['ran']})"
                lines.append(f"| {r['vehicles']} | {ran} | {e['p50_ms']} | {e['p95_ms']} | "
                             f"{e['p99_ms']} | {e['forward_ms']} |")
    if any("adaptation" in r for r in result["ticks"]):
        lines += ["", "| vehicles | alone p50 ms | alone p95 ms | training p50 ms | "
                  "training p95 ms | p95 training / alone |", "|" + "---|" * 6]
        for r in (r for r in result["ticks"] if "adaptation" in r):
            a = r["adaptation"]
            lines.append(f"| {r['vehicles']} | {a['alone']['p50_ms']} | {a['alone']['p95_ms']} | "
                         f"{a['training']['p50_ms']} | {a['training']['p95_ms']} | "
                         f"{a['p95_training_vs_alone']}x |")
    if any("modes" in r for r in result["ticks"]):
        names = list(dict.fromkeys(name for r in result["ticks"] for name in r.get("modes", {})))
        lines += ["", "| vehicles | " + " | ".join(f"{name} p95 ms" for name in names)
                  + " | " + " | ".join(f"{name} / first" for name in names[1:]) + " |",
                  "|" + "---|" * (2 * len(names))]
        for r in (r for r in result["ticks"] if "modes" in r):
            columns = r["modes"]
            lines.append(f"| {r['vehicles']} | " + " | ".join(
                str(columns[name]["p95_ms"]) if name in columns else "-" for name in names)
                + " | " + " | ".join(f"{columns[name]['p95_vs_single']}x" if name in columns
                                     else "-" for name in names[1:]) + " |")
    lines.append(f"\noffline evaluation throughput: {result['eval_samples_per_s']} samples/s "
                 f"(torch at {result['machine'].get('eval_torch_threads', '?')} threads)")
    machine = result["machine"]
    lines.append(f"engine of the main table: {machine.get('engine', '?')}")
    features = ", ".join(machine.get("cpu_features", [])) or "none of " + ", ".join(CPU_FEATURES)
    lines.append(f"CPU: {machine.get('cpu_model', machine['cpu'])}, {machine.get('cpu_count')} "
                 f"cores ({features})")
    if any(r.get("floor_ms") for r in result["ticks"]):
        lines.append("floor: the last tick's own GRU products alone, its shards' shapes and "
                     "counts on as many threads at once, through the kernels' BLAS (median, "
                     "after the row's ticks and after its compared passes)")
    for r in result["ticks"]:
        lines += [f"{r['vehicles']} vehicles: {verdict}" for verdict in r.get("verdicts", [])]
    lines.append(f"{machine['cpu']}, torch {machine['torch']} on {machine['device']}; "
                 f"{machine.get('inference', '')}; {machine['allocator']}; "
                 f"{machine.get('gru_kernels', '')}")
    return "\n".join(lines)
