"""
``recog bench``: tick latency of the node's own code path under load, and eval throughput.

The parts: ``scene`` (the load: a SUMO roundabout tiled until N vehicles drive at once),
``ticks`` (the node's tick timed, variants taking turns tick by tick), ``floor`` (the tick's own
GRU products timed alone: the floor no implementation of this network goes below on this host),
``engines`` (the eager reference and the other inference engines on the same ticks),
``adaptation`` (ticks while the live adaptation worker trains), ``modes`` (K-mode checkpoints
beside the main one) and ``report`` (the ratios of ``report.TARGETS``, verdicts, tables).

Each row states p95 against the floor measured beside it and, with ``--compare-reference``,
against the eager reference of the same checkpoint on the same ticks; docs/benchmarks.md holds
the code to those ratios.
"""
from __future__ import annotations

import json
from pathlib import Path
import platform

import torch

from .adaptation import adaptation_pass
from .choice import choice_pass
from .engines import compared_pass, engines_pass, Plan
from .floor import PARTS, ProductFloor
from .modes import check_compared, modes_pass
from .report import add_ratios, beyond_products, cpu_description, format_table, TARGETS
from .scene import bench_scene
from .ticks import bench_ticks, eval_throughput
from ...accel.runner import PreparedModel
from ...model.checkpoint import load_checkpoint
from ...ros.process import tune_allocator

__all__ = ["add_ratios", "beyond_products", "cpu_description", "format_table", "run_bench",
           "TARGETS"]


def _floors(model, row: dict, device: str) -> ProductFloor | None:
    """Prepare the floor of the last tick's own products (GRU models on the CPU), or None."""
    if device != "cpu" or model.config.rnn != "gru":
        return None
    return ProductFloor(model, row["shards"])


def _row(n: int, model, checkpoint, scene, ticks: int, device: str, naive_ticks: int,
         plan: Plan, adapt: bool, mode_models: dict, choice: bool = False) -> dict:
    """One vehicle count: the node's ticks, the floor beside them, and the compared passes."""
    tracks, lanelet_map = scene
    row, = bench_ticks(model, tracks, lanelet_map, n, ticks, device, naive_ticks, [plan.node])
    # the floor, timed after the row's ticks and again after the compared passes (the host's
    # speed drifts within minutes)
    floor = _floors(model, row, device)
    floors = [floor.measure()] if floor is not None else []
    compared_pass(row, model, scene, ticks, device, plan)
    engines_pass(row, model, scene, ticks, device, plan)
    stage_floors = {}
    if floor is not None:
        floors.append(floor.measure())
        stage_floors = {part: ProductFloor(model, row["shards"], part=part).measure()
                        for part in PARTS}
    add_ratios(row, floors, None if floor is None else floor.gflop, stage_floors)
    if adapt:
        adaptation_pass(row, model, checkpoint, tracks, lanelet_map, ticks, device, plan.node)
    if choice:
        choice_pass(row, model, tracks, lanelet_map, ticks, device, plan.node)
    if mode_models:
        modes_pass(row, model, mode_models, tracks, lanelet_map, ticks, device, plan.node)
    return row


def _machine(model, plan: Plan, rows: list[dict], device: str, allocator: str,
             default_torch_threads: int) -> dict:
    return {"cpu": platform.processor() or platform.machine(), **cpu_description(),
            "torch_threads": plan.node.torch_threads,
            "eval_torch_threads": default_torch_threads,
            "inference_threads": plan.node.inference_threads,
            "torch": torch.__version__, "device": device, "allocator": allocator,
            "engine": rows[0]["engine"] if rows else plan.node.engine,
            "gru_kernels": PreparedModel(model).describe(), "inference": plan.threads_line,
            "compared": "interleaved tick by tick" if plan.compared else None}


def run_bench(vehicle_counts: list[int], ticks: int, device: str, checkpoint=None,
              naive_ticks: int = 3, json_path: Path | None = None,
              compare_reference: bool = False, inference_threads: int = 0,
              engine: str = "auto", compare_engines: tuple[str, ...] = (), adapt: bool = False,
              compare_modes: tuple[Path, ...] = (), choice: bool = False) -> dict:
    """
    Time the node's tick (``engine``) alone, then the compared passes; return the result.

    In the side-by-side pass of ``compare_engines`` the FP32 reference runs first; the engines
    take turns tick by tick. How close each engine's paths are to the reference is
    ``test/accel/test_engines.py``'s check.
    """
    allocator = tune_allocator()  # what the node does at start-up
    default_torch_threads = torch.get_num_threads()
    plan = Plan.make(inference_threads, engine, device, compare_reference, compare_engines,
                     default_torch_threads)
    try:
        model, _ = load_checkpoint(checkpoint, device)
        mode_models = {str(path): load_checkpoint(path, device)[0] for path in compare_modes}
        check_compared(model, mode_models)
        scene = bench_scene()
        rows = [_row(n, model, checkpoint, scene, ticks, device, naive_ticks, plan, adapt,
                     mode_models, choice) for n in vehicle_counts]
        # offline evaluation: one big batch at a time, every core
        torch.set_num_threads(default_torch_threads)
        result = {"ticks": rows,
                  "eval_samples_per_s": round(eval_throughput(model, *scene, device), 1),
                  "machine": _machine(model, plan, rows, device, allocator,
                                      default_torch_threads)}
    finally:  # the node keeps its setting; a library caller gets torch back as it was
        torch.set_num_threads(default_torch_threads)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2) + "\n")
    return result
