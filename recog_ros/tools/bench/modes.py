"""``--compare-modes``: K-mode checkpoints timed on the bench's ticks, beside the main one."""
from __future__ import annotations

from pathlib import Path

from .report import TARGETS
from .ticks import bench_ticks, latency_summary, Variant
from ...model.fit import check_fit, COMPARED


def check_compared(model, mode_models: dict) -> None:
    """Refuse a compared checkpoint that does not fit the bench's (``model.fit.COMPARED``)."""
    for path, other in mode_models.items():
        check_fit(COMPARED, other.config, model.config, f"the bench's checkpoint ({path})")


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
    columns = {f"K={model.config.modes}": {**latency_summary(single), "checkpoint": "bench's"}}
    limit = TARGETS["p95_modes_vs_single"]
    for (path, other), timed in zip(mode_models.items(), compared[1:]):
        ratio = round(timed["p95_ms"] / single["p95_ms"], 2)
        name = f"K={other.config.modes} {other.config.mode_decoder}"
        columns[name] = {**latency_summary(timed), "checkpoint": path,
                         "p95_vs_single": ratio}
        row.setdefault("verdicts", []).append(
            f"{name} ({Path(path).name}): p95 {ratio}x the K={model.config.modes} tick's "
            f"({'met' if ratio <= limit else 'MISSED'}, limit {limit}x)")
    row["modes"] = columns
