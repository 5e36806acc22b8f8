"""
``recog eval``: DE at 1..5 s, ADE and FDE per scenario and overall, with constant velocity.

Errors are in metres, root of squared error, laid out like the paper's appendix table; a
multi-mode model is scored there by its most likely mode, so single- and multi-mode models
compare on one line. Beside it, every model is scored as the INTERACTION benchmark scores: over
all its modes (minADE_K, minFDE_K, miss rate, brier-minFDE) at 3 s and 5 s, the calibration of
its top mode's probability (its table and expected calibration error), how far apart its modes
are (``mode_spread``), and whether they take the exit the target took (``learning.routes``,
where the cache's maps are at hand).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .calibration import best_mode, ECE_BINS, reliability, top_mode_ece
from .samples import SampleSet
from ..common.frames import constant_velocity, STEP_S
from ..common.metrics import displacement_errors, misses

STEPS_PER_S = int(round(1 / STEP_S))
BENCHMARK_HORIZONS_S = (3, 5)  # the INTERPRET horizon, and the packaged models' own


def sample_cv(samples) -> np.ndarray:
    """(N, Tf, 2) future of each sample's target moving on at its current local velocity."""
    last = samples.target_hist[:, -1]
    return constant_velocity(last[:, :2], last[:, 2:4], samples.tf)


def displacement_metrics(prediction: np.ndarray, future: np.ndarray) -> dict[str, float]:
    """ADE, FDE and DE@k s (k s within the horizon) of (N, Tf, 2) arrays."""
    error = displacement_errors(prediction, future)
    out = {"n": int(error.shape[0]), "ADE": float(error.mean()), "FDE": float(error[:, -1].mean())}
    for seconds in range(1, 6):
        if seconds * STEPS_PER_S <= error.shape[1]:
            out[f"DE@{seconds}s"] = float(error[:, seconds * STEPS_PER_S - 1].mean())
    return out


def benchmark_metrics(modes: np.ndarray, probabilities: np.ndarray, future: np.ndarray,
                      steps: int) -> dict[str, float]:
    """
    minADE_K, minFDE_K, miss rate and brier-minFDE over the first ``steps`` steps.

    ``modes`` (N, K, Tf, 2), most likely first, ``probabilities`` (N, K); a single path is K = 1
    with p = 1. ``top_ADE`` / ``top_FDE`` score the most likely mode alone.
    Brier-minFDE is the min-FDE mode's FDE plus (1 - its probability) squared; a case misses
    when every mode misses.
    """
    modes, future = modes[:, :, :steps], future[:, :steps]
    error = displacement_errors(modes, future[:, None])
    ade, fde = error.mean(-1), error[..., -1]
    best = fde.argmin(1)
    rows = np.arange(len(fde))
    return {"n": int(len(fde)), "K": int(modes.shape[1]), "minADE": float(ade.min(1).mean()),
            "minFDE": float(fde.min(1).mean()),
            # the most likely mode (modes come most likely first): the single-path figures
            "top_ADE": float(ade[:, 0].mean()), "top_FDE": float(fde[:, 0].mean()),
            "miss_rate": float(misses(modes, future).all(1).mean()),
            "brier_minFDE": float((fde[rows, best]
                                   + (1.0 - probabilities[rows, best]) ** 2).mean())}


def calibration(modes: np.ndarray, probabilities: np.ndarray, future: np.ndarray,
                bins: int = ECE_BINS) -> list[dict]:
    """Tabulate the top mode's reliability (``calibration.reliability``), in the ECE's bins."""
    return reliability(probabilities, best_mode(modes, future), bins)


def benchmark_table(modes: np.ndarray, probabilities: np.ndarray,
                    future: np.ndarray) -> dict[str, dict]:
    """``benchmark_metrics`` and ``calibration`` at each of ``BENCHMARK_HORIZONS_S`` in reach."""
    table = {}
    for seconds in BENCHMARK_HORIZONS_S:
        steps = seconds * STEPS_PER_S
        if steps <= future.shape[1]:
            table[f"{seconds}s"] = {
                **benchmark_metrics(modes, probabilities, future, steps),
                "ece": top_mode_ece(modes[:, :, :steps], probabilities, future[:, :steps]),
                "calibration": calibration(modes[:, :, :steps], probabilities, future[:, :steps])}
    return table


def mode_spread(modes: np.ndarray) -> dict[str, float]:
    """
    How far apart a model's modes are: mean distance of the modes' last points (m).

    ``pairwise_m``: over every pair of modes of a sample; ``from_top_m``: of each other mode from
    the most likely one. Modes collapsed into one path give 0.
    """
    k = modes.shape[1]
    if k == 1:
        return {"pairwise_m": 0.0, "from_top_m": 0.0}
    last = modes[:, :, -1]
    distance = np.linalg.norm(last[:, :, None] - last[:, None, :], axis=-1)  # (N, K, K)
    upper = np.triu_indices(k, 1)
    return {"pairwise_m": float(distance[:, upper[0], upper[1]].mean()),
            "from_top_m": float(distance[:, 0, 1:].mean())}


def method_name(config, taken: set[str]) -> str:
    base = config.variant if config.modes == 1 else f"{config.variant}-K{config.modes}"
    name = base
    if name in taken:
        name = f"{base}-{config.rnn}-{config.gnn}-{config.inputs}" + (
            f"-{config.mode_decoder}" if config.modes > 1 else "")
    k = 2
    base = name
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    return name


def evaluate(data: Path, checkpoints: list[Path | None], device: str = "cpu") -> list[dict]:
    """Score constant velocity and every checkpoint on the sample cache ``data`` (the rows)."""
    from ..accel.predict import predict_modes
    from ..model.checkpoint import load_checkpoint, resolve
    from ..model.fit import samples_problem

    from .routes import coverage, road_maps
    samples = SampleSet.load(data)
    roads = road_maps(samples)  # none where the cache's root and its maps are not here
    single = sample_cv(samples)
    methods = [("CV", single[:, None], np.ones((len(single), 1)))]
    taken = {"CV"}
    for path in checkpoints:
        model, _ = load_checkpoint(path, device)
        problem = samples_problem(model.config, samples.th, samples.tf)
        if problem is not None:
            from ..common.errors import CheckpointError
            raise CheckpointError(resolve(path), f"{problem} ({data})")
        name = method_name(model.config, taken)
        taken.add(name)
        methods.append((name, *predict_modes(model, samples, device=device)))
    rows = []
    for name, modes, probabilities in methods:
        prediction = modes[:, 0]  # the most likely mode
        for s, scenario in enumerate(samples.scenarios):
            pick = samples.scenario_index == s
            if pick.any():
                rows.append({"method": name, "scenario": scenario,
                             **displacement_metrics(prediction[pick], samples.future[pick])})
        rows.append({"method": name, "scenario": "ALL",
                     **displacement_metrics(prediction, samples.future),
                     # as the INTERACTION benchmark scores (a single path: K = 1, p = 1)
                     "benchmark": benchmark_table(modes, probabilities, samples.future),
                     "calibration": calibration(modes, probabilities, samples.future),
                     "mode_spread": mode_spread(modes),
                     "routes": coverage(modes, samples, roads) if roads else None})
    return rows


def _share(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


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
        lines += ["", "| method | horizon | K | n | minADE | minFDE | miss rate | brier-minFDE | "
                  "most likely ADE / FDE |", "|---|---|---|---|---|---|---|---|---|"]
        for r in scored:
            for horizon, b in r["benchmark"].items():
                lines.append(f"| {r['method']} | {horizon} | {b['K']} | {b['n']} | "
                             f"{b['minADE']:.3f} | {b['minFDE']:.3f} | {b['miss_rate']:.3f} | "
                             f"{b['brier_minFDE']:.3f} | {b['top_ADE']:.3f} / "
                             f"{b['top_FDE']:.3f} |")
        several = [r for r in scored if r["benchmark"] and
                   next(iter(r["benchmark"].values()))["K"] > 1]
        if several:
            lines += ["", "| method | horizon | expected calibration error of the top mode |",
                      "|---|---|---|"]
            lines += [f"| {r['method']} | {horizon} | {b['ece']:.3f} |"
                      for r in several for horizon, b in r["benchmark"].items()]
            lines += ["", "| method | horizon | top-mode p | n | mean p | share best |",
                      "|---|---|---|---|---|---|"]
            for r in several:
                for horizon, b in r["benchmark"].items():
                    for c in b["calibration"]:
                        mean_p = "-" if c["mean_p"] is None else f"{c['mean_p']:.3f}"
                        share = "-" if c["best_share"] is None else f"{c['best_share']:.3f}"
                        lines.append(f"| {r['method']} | {horizon} | {c['p_from']:.1f}-"
                                     f"{c['p_to']:.1f} | {c['n']} | {mean_p} | {share} |")
            lines += ["", "| method | modes' end points apart, pairwise (m) | from the top "
                      "mode (m) |", "|---|---|---|"]
            lines += [f"| {r['method']} | {r['mode_spread']['pairwise_m']:.3f} | "
                      f"{r['mode_spread']['from_top_m']:.3f} |" for r in several]
    routed = [r for r in scored if r.get("routes") and r["routes"]["all"]["targets"]]
    if routed:
        from .routes import JUNCTION_SCENES
        lines += ["", "| method | route coverage, intersections and roundabouts (targets) | "
                  + "".join(f"{word.lower()}s | " for word in JUNCTION_SCENES)
                  + "most likely mode's | a mode on the exit road by 5 s | all scenes (targets) |",
                  "|---" * (5 + len(JUNCTION_SCENES)) + "|"]
        for r in routed:
            j, a = r["routes"]["junctions"], r["routes"]["all"]
            kinds = [r["routes"].get(word, {}) for word in JUNCTION_SCENES]
            lines.append(f"| {r['method']} | {_share(j['route_coverage'])} ({j['targets']}) | "
                         + " | ".join(f"{_share(k.get('route_coverage'))} ({k.get('targets', 0)})"
                                      for k in kinds)
                         + f" | {_share(j['top_share'])} | {_share(j['reached_share'])} | "
                         f"{_share(a['route_coverage'])} ({a['targets']}) |")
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
