"""
``--choice``: the node's ticks with the live model choice on, against ticks with it off.

With the choice on, the model not published (the packaged GR beside the bench's GH) predicts in
the shadow on a fifth of each tick's targets (``predictor.choice``). Both variants load the same
two models and take turns tick by tick; ``report.TARGETS`` holds the choice to
``p95_choice_vs_alone`` of the tick without it. The shadow runs once the output is out
(``Predictor.score_pending``), so it delays no output; what it costs the core afterwards is
``after_output_ms`` (the shadow and the scoring, median), which the next tick must not need.
"""
from __future__ import annotations

from .report import TARGETS
from .ticks import bench_ticks, latency_summary, Variant


def choice_pass(row: dict, model, tracks, lanelet_map, ticks: int, device: str,
                node: Variant) -> None:
    """Time the ticks with and without the model choice, taking turns: ``row["choice"]``."""
    packaged_no_map = (("no_map_checkpoint", ""),)  # the default no-map model
    alone = Variant(node.inference_threads, node.torch_threads, node.engine,
                    settings=packaged_no_map + (("model_choice", False),))
    choosing = Variant(node.inference_threads, node.torch_threads, node.engine,
                       settings=packaged_no_map + (("model_choice", True),))
    off, on = bench_ticks(model, tracks, lanelet_map, row["vehicles"], ticks, device, 0,
                          [alone, choosing])
    ratio = round(on["p95_ms"] / off["p95_ms"], 3)
    limit = TARGETS["p95_choice_vs_alone"]
    row["choice"] = {name: {**latency_summary(part),
                            "after_output_ms": part["breakdown_ms"]["score_ms"]}
                     for name, part in (("off", off), ("on", on))}
    row["choice"]["p95_choice_vs_alone"] = ratio
    row.setdefault("verdicts", []).append(
        f"p95 with the model choice on {ratio}x the p95 without it: "
        + ("met" if ratio <= limit else "missed") + f" (target {limit}x)")
