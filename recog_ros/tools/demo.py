"""
The README's main job: replay a bundled bag into the predictor node and report what it did.

``ros.bag_session`` runs the node on the bag and records what a planner receives; this prints a
summary (targets per tick, processing time p50/p95, realized ADE/FDE of the model and of constant
velocity against the bag's own future) and writes a PNG of predicted paths over the map.
"""
from __future__ import annotations

import json
from pathlib import Path
import shutil
import sys

import numpy as np

from .plotting import plot_replay_predictions
from ..common.frames import constant_velocity
from ..common.metrics import displacement_errors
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
            # over every mode (a single path is one), the node's rolling window at the end
            "window_ade_m": float(last.get("realized_ade_m", "nan")),
            "window_min_ade_k_m": float(last.get("realized_min_ade_k_m", "nan")),
            "window_miss_rate": float(last.get("realized_miss_rate", "nan")),
            "fallbacks_last_tick": int(last.get("fallbacks", 0)),
            # which model went out at the end, and how often the choice and the guard switched
            "model_choice": last.get("model_choice", ""),
            "model_choice_switches": int(last.get("model_choice_switches", 0)),
            "guard_switches": int(last.get("guard_switches", 0))}


def realized_by_part(records: dict, bag: Path, parts: int = 3) -> list[dict]:
    """
    Realized ADE of the published paths and of constant velocity, per part of the replay.

    Each prediction is scored against what the bag's vehicles then did, over the steps the bag
    holds; the parts split the predictions by stamp into equal spans of time. It is the
    measure of learning live: the last part against the first shows what the site taught.
    """
    from ..data.bag import read_bag
    from ..learning.samples import dense_states
    from ..data.interaction.tracks import parse_track_label

    tracks, _ = read_bag(bag)
    grid, ids, _, first = dense_states(tracks)
    predictions = [p for p in records["predictions"] if p[1]]
    if not predictions:
        return []
    stamps = np.array([s for s, _, _ in predictions], np.int64)
    edges = np.linspace(stamps.min(), stamps.max() + 1, parts + 1)
    sums = np.zeros((parts, 3))  # model error, cv error, points
    for stamp, labels, paths in predictions:
        frame = int(round(stamp / 1e8)) - int(first)
        track = np.searchsorted(ids, [parse_track_label(label.rpartition("/")[2])
                                      for label in labels])
        steps = np.arange(1, paths.shape[1])
        columns = frame + steps
        inside = columns < grid.shape[1]
        steps, columns = steps[inside], columns[inside]
        truth = grid[track[:, None], columns[None, :], :2]
        now = grid[track, frame]
        cv = constant_velocity(now[:, :2], now[:, 2:4], steps)
        valid = np.isfinite(truth).all(-1) & np.isfinite(now[:, :4]).all(-1)[:, None]
        part = min(int(np.searchsorted(edges, stamp, side="right")) - 1, parts - 1)
        sums[part] += (displacement_errors(paths[:, steps], truth)[valid].sum(),
                       displacement_errors(cv, truth)[valid].sum(), valid.sum())
    return [{"part": i + 1, "from_s": round((edges[i] - edges[0]) / 1e9, 1),
             "ade_m": round(float(m / n), 4) if n else None,
             "cv_ade_m": round(float(c / n), 4) if n else None, "points": int(n)}
            for i, (m, c, n) in enumerate(sums)]


def _span_s(records: dict) -> float:
    """Seconds from the first prediction's stamp to the last one's."""
    stamps = [stamp for stamp, labels, _ in records["predictions"] if labels]
    return (max(stamps) - min(stamps)) / 1e9 if stamps else 0.0


def run_demo(bag: Path, out: Path, rate: float = 2.0, checkpoint: str | None = None,
             adapt: bool = True, adaptation_dir: Path | None = None) -> int:
    """
    Replay ``bag`` into the node as a stack would and write what a planner received.

    The node runs with its defaults, learning on; ``adapt`` False freezes it. It learns in
    ``out/adaptation``, emptied first (a fresh site: what an earlier demo learnt is not
    resumed), or in ``adaptation_dir`` as it is (a node that has learnt other sites before).
    """
    out.mkdir(parents=True, exist_ok=True)
    print(f"replaying {bag} into the predictor at {rate}x (use_sim_time, "
          f"{'learning' if adapt else 'frozen'}) ...", flush=True)
    extra = ["-p", "adaptation:=false"]
    if adapt:
        folder = adaptation_dir
        if folder is None:
            folder = out / "adaptation"
            shutil.rmtree(folder, ignore_errors=True)
        extra = ["-p", f"adaptation_dir:={Path(folder).resolve()}"]
    records = run_node_on_bag(bag, rate, checkpoint, extra_params=extra)
    summary = {"bag": str(bag), **summarise(records)}
    thirds = realized_by_part(records, bag)
    summary["realized_by_third"] = thirds
    minutes = max(1, int(round(_span_s(records) / 60)))
    summary["realized_by_minute"] = realized_by_part(records, bag, parts=minutes)
    summary["last_third_vs_first"] = (round(thirds[-1]["ade_m"] / thirds[0]["ade_m"], 3)
                                      if thirds and thirds[0]["ade_m"] else None)
    if adapt:
        last = records["diagnostics"][-1] if records["diagnostics"] else {}
        summary["adaptation"] = {key: int(last.get(f"adaptation_{key}", 0)) for key in (
            "swaps", "rounds", "samples", "evicted", "worker_deaths")}
        summary["adaptation"].update({key: last[key] for key in last if key.startswith((
            "adaptation_refus", "swap_rollbacks", "adaptation_last_ref", "adaptation_reference"))})
        summary["adaptation"]["last_swap_validation_ade_m"] = last.get(
            "adaptation_swap_validation_ade_m", "")
        for key in ("learning", "prior_sources"):
            summary["adaptation"][key] = last.get(f"adaptation_{key}", "")
    summary["picture"] = str(plot_replay_predictions(bag, records, out / "predictions.png"))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "predictor.log").write_text(records["log"])
    print(json.dumps(summary, indent=2))
    if summary["ticks"] == 0:
        print("error: no prediction arrived; see", out / "predictor.log", file=sys.stderr)
        return 1
    return 0
