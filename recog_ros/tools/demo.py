"""
The README's main job: replay a bundled bag into the predictor node and report what it did.

``ros.bag_session`` runs the node on the bag and records what a planner receives; this prints a
summary (targets per tick, processing time p50/p95, realized ADE/FDE of the model and of constant
velocity against the bag's own future) and writes a PNG of predicted paths over the map.
"""
from __future__ import annotations

import json
from pathlib import Path
import sys

import numpy as np

from .plotting import plot_replay_predictions
from ..ros.bag_session import run_node_on_bag


def summarise(records: dict) -> dict:
    predictions = records["predictions"]
    targets = np.array([len(labels) for _, labels, _ in predictions])
    processing = np.array(records["processing_ms"] or [np.nan])
    last = records["diagnostics"][-1] if records["diagnostics"] else {}
    return {"ticks": len(predictions), "messages_replayed": records.get("published"),
            "targets_per_tick_mean": round(float(targets.mean()), 2) if targets.size else 0.0,
            "targets_per_tick_max": int(targets.max()) if targets.size else 0,
            "processing_time_ms_p50": round(float(np.percentile(processing, 50)), 2),
            "processing_time_ms_p95": round(float(np.percentile(processing, 95)), 2),
            # every prediction whose 5 s future the bag contains, scored by the node itself
            "realized_ade_m": float(last.get("cumulative_ade_m", "nan")),
            "realized_fde_m": float(last.get("cumulative_fde_m", "nan")),
            "realized_cv_ade_m": float(last.get("cumulative_cv_ade_m", "nan")),
            "realized_cv_fde_m": float(last.get("cumulative_cv_fde_m", "nan")),
            "realized_samples": int(last.get("cumulative_samples", 0)),
            "fallbacks_last_tick": int(last.get("fallbacks", 0))}


def run_demo(bag: Path, out: Path, rate: float = 2.0, checkpoint: str | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    print(f"replaying {bag} into the predictor at {rate}x (use_sim_time) ...", flush=True)
    records = run_node_on_bag(bag, rate, checkpoint)
    summary = {"bag": str(bag), **summarise(records)}
    summary["picture"] = str(plot_replay_predictions(bag, records, out / "predictions.png"))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "predictor.log").write_text(records["log"])
    print(json.dumps(summary, indent=2))
    if summary["ticks"] == 0:
        print("error: no prediction arrived; see", out / "predictor.log", file=sys.stderr)
        return 1
    return 0
