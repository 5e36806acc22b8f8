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
        rows.append({"method": name, "scenario": "ALL",
                     **displacement_metrics(prediction, samples.future)})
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
    markdown = "\n".join(lines) + "\n"
    if out_prefix is not None:
        out_prefix.parent.mkdir(parents=True, exist_ok=True)
        out_prefix.with_suffix(".md").write_text(markdown)
        with out_prefix.with_suffix(".csv").open("w", newline="") as handle:
            writer = csv.DictWriter(handle,
                                    fieldnames=["method", "scenario", "n", "ADE", "FDE",
                                                *horizons])
            writer.writeheader()
            writer.writerows(rows)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    return markdown
