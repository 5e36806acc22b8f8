"""
``recog eval``: DE at 1..5 s, ADE and FDE per scenario and overall, with constant velocity.

Errors are in metres, root of squared error, laid out like the paper's appendix table.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .samples import SampleSet
from ..common.frames import step_offsets, STEP_S

STEPS_PER_S = int(round(1 / STEP_S))
BENCHMARK_HORIZONS_S = (3, 5)  # the INTERPRET horizon, and the packaged models' own


def constant_velocity(target_hist: np.ndarray, tf: int) -> np.ndarray:
    """(N, Tf, 2) future of each target moving on with its current local velocity."""
    velocity = target_hist[:, -1, 2:4]
    t = step_offsets(tf).astype(np.float32)[None, :, None]
    return target_hist[:, -1:, :2] + velocity[:, None, :] * t


def displacement_metrics(prediction: np.ndarray, future: np.ndarray) -> dict[str, float]:
    """ADE, FDE and DE@k s (k s within the horizon) of (N, Tf, 2) arrays."""
    error = np.linalg.norm(prediction - future, axis=-1)
    out = {"n": int(error.shape[0]), "ADE": float(error.mean()), "FDE": float(error[:, -1].mean())}
    for seconds in range(1, 6):
        if seconds * STEPS_PER_S <= error.shape[1]:
            out[f"DE@{seconds}s"] = float(error[:, seconds * STEPS_PER_S - 1].mean())
    return out


# INTERPRET's miss: the final-step error in the ground truth's final heading
MISS_LATERAL_M = 1.0
MISS_LONGITUDINAL_M = ((1.4, 1.0), (11.0, 2.0))  # (speed m/s, limit m): linear between, flat out
STANDING_STEP_M = 0.01  # a last step shorter than this has no heading of its own


def miss_limits(speed: np.ndarray) -> np.ndarray:
    """Longitudinal limit (m) of a miss at the ground truth's final speed (m/s)."""
    (low_v, low_m), (high_v, high_m) = MISS_LONGITUDINAL_M
    return np.interp(speed, [low_v, high_v], [low_m, high_m])


def misses(modes: np.ndarray, future: np.ndarray) -> np.ndarray:
    """
    (N, K) bool: mode k of sample i misses at the last step of ``future`` (INTERPRET's rule).

    The error is rotated into the ground truth's final heading (that of its last step; a
    standing vehicle keeps its own frame's heading, +x); a miss is lateral over 1 m or
    longitudinal over the speed-dependent limit of :func:`miss_limits`.
    """
    last = future[:, -1] - future[:, -2]
    step = np.linalg.norm(last, axis=-1)
    heading = np.where(step > STANDING_STEP_M, np.arctan2(last[:, 1], last[:, 0]), 0.0)
    error = modes[:, :, -1] - future[:, None, -1]
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    longitudinal = error[..., 0] * c + error[..., 1] * s
    lateral = -error[..., 0] * s + error[..., 1] * c
    limit = miss_limits(step / STEP_S)[:, None]
    return (np.abs(lateral) > MISS_LATERAL_M) | (np.abs(longitudinal) > limit)


def benchmark_metrics(modes: np.ndarray, probabilities: np.ndarray, future: np.ndarray,
                      steps: int) -> dict[str, float]:
    """
    minADE_K, minFDE_K, miss rate and brier-minFDE over the first ``steps`` steps.

    ``modes`` (N, K, Tf, 2), ``probabilities`` (N, K); a single path is K = 1 with p = 1.
    Brier-minFDE is the min-FDE mode's FDE plus (1 - its probability) squared; a case misses
    when every mode misses.
    """
    modes, future = modes[:, :, :steps], future[:, :steps]
    error = np.linalg.norm(modes - future[:, None], axis=-1)
    ade, fde = error.mean(-1), error[..., -1]
    best = fde.argmin(1)
    rows = np.arange(len(fde))
    return {"n": int(len(fde)), "K": int(modes.shape[1]), "minADE": float(ade.min(1).mean()),
            "minFDE": float(fde.min(1).mean()),
            "miss_rate": float(misses(modes, future).all(1).mean()),
            "brier_minFDE": float((fde[rows, best]
                                   + (1.0 - probabilities[rows, best]) ** 2).mean())}


def calibration(modes: np.ndarray, probabilities: np.ndarray, future: np.ndarray,
                bins: int = 5) -> list[dict]:
    """Top mode's probability against how often it was the min-FDE mode, in equal bins."""
    fde = np.linalg.norm(modes[:, :, -1] - future[:, None, -1], axis=-1)
    top = probabilities.argmax(1)
    p_top = probabilities[np.arange(len(top)), top]
    hit = top == fde.argmin(1)
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.searchsorted(edges, p_top, side="right") - 1, 0, bins - 1)
    return [{"p_from": round(float(edges[b]), 3), "p_to": round(float(edges[b + 1]), 3),
             "n": int((index == b).sum()),
             "mean_p": float(p_top[index == b].mean()) if (index == b).any() else None,
             "best_share": float(hit[index == b].mean()) if (index == b).any() else None}
            for b in range(bins)]


def method_name(config, taken: set[str]) -> str:
    name = config.variant
    if name in taken:
        name = f"{config.variant}-{config.rnn}-{config.gnn}-{config.inputs}"
    k = 2
    base = name
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    return name


def evaluate(data: Path, checkpoints: list[Path | None], device: str = "cpu") -> list[dict]:
    from ..model.checkpoint import load_checkpoint
    from .train import predict

    samples = SampleSet.load(data)
    methods = [("CV", constant_velocity(samples.target_hist, samples.tf))]
    taken = {"CV"}
    for path in checkpoints:
        model, _ = load_checkpoint(path, device)
        if model.config.tf != samples.tf or model.config.th > samples.th:
            from ..common.errors import CheckpointError
            raise CheckpointError(path or "packaged model",
                                  f"checkpoint predicts Tf={model.config.tf} from "
                                  f"Th={model.config.th}; the samples in {data} have "
                                  f"Th={samples.th}, Tf={samples.tf}")
        name = method_name(model.config, taken)
        taken.add(name)
        methods.append((name, predict(model, samples, device=device)))
    rows = []
    for name, prediction in methods:
        for s, scenario in enumerate(samples.scenarios):
            pick = samples.scenario_index == s
            if pick.any():
                rows.append({"method": name, "scenario": scenario,
                             **displacement_metrics(prediction[pick], samples.future[pick])})
        modes, probabilities = prediction[:, None], np.ones((len(prediction), 1))
        rows.append({"method": name, "scenario": "ALL",
                     **displacement_metrics(prediction, samples.future),
                     # as the INTERACTION benchmark scores (a single path: K = 1, p = 1)
                     "benchmark": {f"{seconds}s": benchmark_metrics(
                         modes, probabilities, samples.future, seconds * STEPS_PER_S)
                         for seconds in BENCHMARK_HORIZONS_S
                         if seconds * STEPS_PER_S <= samples.tf},
                     "calibration": calibration(modes, probabilities, samples.future)})
    return rows


def write_tables(rows: list[dict], out_prefix: Path | None, json_path: Path | None) -> str:
    """Markdown (returned and written), CSV and JSON of the evaluation rows."""
    horizons = [k for k in ("DE@1s", "DE@2s", "DE@3s", "DE@4s", "DE@5s") if k in rows[0]]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    cell = {(r["method"], r["scenario"]): r for r in rows}
    lines = ["| scenario | method | n | " + " | ".join(horizons) + " | ADE / FDE (m) |",
             "|---|---|---|" + "---|" * len(horizons) + "---|"]
    for scenario in scenarios:
        for method in methods:
            r = cell.get((method, scenario))
            if r is None:
                continue
            cells = " | ".join(f"{r[h]:.3f}" for h in horizons)
            lines.append(f"| {scenario} | {method} | {r['n']} | {cells} | "
                         f"{r['ADE']:.3f} / {r['FDE']:.3f} |")
    scored = [r for r in rows if r.get("benchmark")]
    if scored:
        lines += ["", "| method | horizon | K | n | minADE | minFDE | miss rate | brier-minFDE |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in scored:
            for horizon, b in r["benchmark"].items():
                lines.append(f"| {r['method']} | {horizon} | {b['K']} | {b['n']} | "
                             f"{b['minADE']:.3f} | {b['minFDE']:.3f} | {b['miss_rate']:.3f} | "
                             f"{b['brier_minFDE']:.3f} |")
    markdown = "\n".join(lines) + "\n"
    if out_prefix is not None:
        out_prefix.parent.mkdir(parents=True, exist_ok=True)
        out_prefix.with_suffix(".md").write_text(markdown)
        with out_prefix.with_suffix(".csv").open("w", newline="") as handle:
            writer = csv.DictWriter(handle,
                                    fieldnames=["method", "scenario", "n", "ADE", "FDE",
                                                *horizons], extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    return markdown
