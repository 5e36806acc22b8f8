"""
The compared passes: the node's tick beside the eager reference, and engines side by side.

``--compare-reference`` runs the node's way again, taking turns tick by tick with the network's
own modules (``reference``) and, with several inference threads, with one forward pass of all
targets at torch's default thread count. ``--compare-engines`` runs the FP32 reference first and
each named engine (``accel.engines``) after it, on the same ticks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .ticks import bench_ticks, latency_summary, Variant
from ...predictor.runtime import configure_inference_threads


@dataclass
class Plan:
    """How the node's tick runs, and what it is compared with, tick by tick."""

    node: Variant
    threads_line: str
    compared: list[Variant] = field(default_factory=list)  # taking turns with the node's way
    engines: list[Variant] = field(default_factory=list)   # side by side

    @classmethod
    def make(cls, inference_threads: int, engine: str, device: str, compare_reference: bool,
             compare_engines: tuple[str, ...], default_torch_threads: int) -> "Plan":
        """Configure the threads as the node does and name every compared variant."""
        import torch
        threads, threads_line = (configure_inference_threads(inference_threads)
                                 if device == "cpu"
                                 else (1, "inference: one forward pass per tick on cuda"))
        node = Variant(threads, torch.get_num_threads(), engine)
        plan = cls(node, threads_line)
        if compare_reference:
            plan.compared.append(Variant(threads, node.torch_threads, "reference"))
            if threads > 1:  # one forward pass of all targets at torch's default threads
                plan.compared.append(Variant(1, default_torch_threads, engine))
        if compare_engines:
            plan.engines = [Variant(threads, node.torch_threads, "reference")] + [
                Variant(threads, node.torch_threads, name) for name in compare_engines
                if name != "reference"]
        return plan


def compared_pass(row: dict, model, scene, ticks: int, device: str, plan: Plan) -> None:
    """Time the node's way again, taking turns with the reference (``interleaved``, ...)."""
    if not plan.compared:
        return
    variants = [plan.node] + plan.compared
    compared = bench_ticks(model, *scene, row["vehicles"], ticks, device, 0, variants)
    for name, other in zip(("interleaved", "reference", "one_forward"), compared):
        row[name] = latency_summary(other)


def engines_pass(row: dict, model, scene, ticks: int, device: str, plan: Plan) -> None:
    """Every engine of ``--compare-engines`` on the row's ticks: ``row["engines"]``."""
    if not plan.engines:
        return
    compared = bench_ticks(model, *scene, row["vehicles"], ticks, device, 0, plan.engines)
    row["engines"] = {variant.engine: {**latency_summary(other), "ran": other["engine"]}
                      for variant, other in zip(plan.engines, compared)}
