"""
``recog train``: the paper's schedule (Adam 1e-3 halved after epochs 1, 2, 4, 6; ADE loss).

One process on CPU by default; under ``torchrun`` it runs DistributedDataParallel (gloo on CPU,
nccl on CUDA), each rank on its share of the samples, rank 0 writing the best-on-val checkpoint.
"""
from __future__ import annotations

from dataclasses import replace
import json
from pathlib import Path
import time
from typing import Callable

import numpy as np
import torch

from .batches import make_batch
from .distributed import join_process_group, leave_process_group, rank_and_world
from .samples import is_validation_recording, SampleSet
from ..accel.predict import most_likely_ade
from ..common.errors import RecogError
from ..model.checkpoint import save_checkpoint
from ..model.fit import check_samples
from ..model.loss import multimodal_loss
from ..model.network import ModelConfig, ReCoG

MILESTONES = (1, 2, 4, 6)
LEARNING_RATE = 1e-3  # the paper's, from scratch


def split_train_val(samples: SampleSet) -> tuple[np.ndarray, np.ndarray]:
    """Whole scenarios (recordings) held out deterministically when no --val is given."""
    held = np.array([is_validation_recording(name) for name in samples.scenarios])
    if held.all() or not held.any():
        held = np.zeros(len(samples.scenarios), bool)
        held[-1] = len(samples.scenarios) > 1
    is_val = held[samples.scenario_index]
    if not is_val.any():
        raise RecogError("cannot hold out validation data from a single recording: pass --val DIR")
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def train(data: Path, out: Path, config: ModelConfig | None, epochs: int = 10,
          batch_size: int = 64, val: Path | None = None, seed: int = 0, device: str = "cpu",
          progress: bool = True, max_samples: int | None = None, map_dropout: float = 0.0,
          neighbour_dropout: float = 0.0, standing_share: float = 0.0,
          init: Path | None = None, lr: float = LEARNING_RATE, modes: int | None = None,
          mode_decoder: str | None = None, top_mode_weight: float | None = None,
          endpoint_weight: float | None = None, cruise_share: float | None = None) -> dict:
    """
    Train on a sample cache and write the best-on-validation checkpoint to ``out``.

    ``init`` fine-tunes from a checkpoint: the architecture, Th and Tf are then the checkpoint's
    (``config`` must be None), and samples of another Th / Tf are refused; ``modes`` with it
    starts a multi-mode model from a single-mode one (``initial_model``). The mode settings left
    None take ``MODE_DEFAULTS`` for K > 1 and 0 for one path; a K > 1 model's temperature is
    fitted on the validation data at the end (``learning.calibration``).
    """
    rank, world = rank_and_world()
    joined = join_process_group(device)
    if device == "cuda" and not torch.cuda.is_available():
        raise RecogError("--device cuda given but no CUDA device is available")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    samples = SampleSet.load(data)
    if init is not None:
        model, _ = initial_model(init, device, modes, mode_decoder)
        config = model.config
    check_samples(config, samples.th, samples.tf, data)
    if val is not None:
        val_samples = SampleSet.load(val)
        check_samples(config, val_samples.th, val_samples.tf, val)
        train_index = np.arange(len(samples))
    else:
        train_index, val_index = split_train_val(samples)
        val_samples = samples.subset(val_index)
    if max_samples:
        train_index = rng.permutation(train_index)[:max_samples]
    if init is None:
        model = ReCoG(config).to(device)
    chosen = mode_settings(config.modes, top_mode_weight=top_mode_weight,
                           endpoint_weight=endpoint_weight, cruise_share=cruise_share)
    summary = {"train_data": str(data), "val_data": str(val or data),
               "train_samples": int(len(train_index)), "val_samples": len(val_samples),
               "scenarios": samples.scenarios, "stride_s": samples.meta.get("stride_s"),
               "epochs": epochs, "batch_size": batch_size, "seed": seed, "lr": lr,
               "init": str(init) if init is not None else None,
               "map_dropout": map_dropout, "neighbour_dropout": neighbour_dropout,
               "standing_share": standing_share, "output": config.output, "modes": config.modes,
               **chosen, "world_size": world}

    def improved(model: ReCoG, best: float, history: list) -> None:
        if rank == 0:
            save_checkpoint(out, model, summary, {"best_val_ade": best, "history": history})

    result = fit(model, samples, train_index, val_samples, improved, epochs, batch_size, lr, rng,
                 device, progress and not rank, augmentation={
                     "map_dropout": map_dropout, "neighbour_dropout": neighbour_dropout,
                     "standing_share": standing_share, "cruise_share": chosen["cruise_share"]},
                 rank=rank, world=world, mode_loss=mode_loss_of({"data_summary": chosen}))
    if config.modes > 1 and rank == 0 and Path(out).is_file():
        result["calibration"] = calibrate_checkpoint(out, val_samples, device)
    leave_process_group(joined)
    return result


#: what ``recog train --modes K`` (K > 1) uses for the settings not given; each was measured
#: against one path trained on the same data (docs/model.md, "How the training choices were
#: decided"): the most likely mode's ADE in the loss, the end point in the winner's error, and
#: lone cars cruising a straight road, without which the most likely mode sped a lone car up
MODE_DEFAULTS = {"top_mode_weight": 1.0, "endpoint_weight": 1.0, "cruise_share": 0.05}


def mode_settings(modes: int, **given: float | None) -> dict[str, float]:
    """Give a training's mode settings: those given, the rest ``MODE_DEFAULTS`` (K > 1) or 0."""
    return {name: float(given.get(name) if given.get(name) is not None
                        else default if modes > 1 else 0.0)
            for name, default in MODE_DEFAULTS.items()}


def calibrate_checkpoint(path: Path, samples: SampleSet, device: str = "cpu",
                         out: Path | None = None, **noted) -> dict:
    """
    Fit the temperature of the K > 1 checkpoint at ``path`` on ``samples``; write it to ``out``.

    ``out`` defaults to ``path``; weights, summary and metrics are kept, and the fit (with
    ``noted``) joins the metrics as ``calibration``.
    """
    from .calibration import calibrate
    from ..common.errors import CheckpointError
    from ..model.checkpoint import load_checkpoint, resolve
    model, payload = load_checkpoint(path, device)
    if model.config.modes == 1:
        raise CheckpointError(resolve(path), "a single-mode model has no mode probabilities to "
                              "calibrate")
    record = {**calibrate(model, samples, device), **noted}
    model.config = replace(model.config, mode_temperature=record["temperature"])
    save_checkpoint(out or path, model, payload.get("data_summary", {}),
                    {**payload.get("metrics", {}), "calibration": record})
    return record


def mode_loss_of(payload: dict) -> dict[str, float]:
    """Return the mode loss weights a checkpoint was trained with (``multimodal_loss``'s)."""
    summary = payload.get("data_summary", {})
    return {"top_weight": float(summary.get("top_mode_weight", 0.0)),
            "endpoint_weight": float(summary.get("endpoint_weight", 0.0))}


def initial_model(path: Path, device: str = "cpu", modes: int | None = None,
                  mode_decoder: str | None = None) -> tuple[ReCoG, dict]:
    """
    Load the model a fine-tuning starts from (in training mode) and its whole checkpoint.

    ``modes`` K > 1 of a single-mode checkpoint starts a K-mode model from it: every weight of
    the same name and shape is the checkpoint's (encoders, graph, RNN_dec); the mode heads (FC4
    of K outputs, the scores, the embeddings) start from their own initialisation, so the modes
    differ from the first step. Anything else than widening a single-mode model is refused.
    """
    from ..model.checkpoint import load_checkpoint
    model, payload = load_checkpoint(path, device)
    if modes is None or modes == model.config.modes:
        if mode_decoder is not None and mode_decoder != model.config.mode_decoder:
            raise RecogError(f"--init {path}: its modes are decoded by "
                             f"{model.config.mode_decoder!r}; drop --mode-decoder")
        return model.train(), payload
    if model.config.modes != 1:
        raise RecogError(f"--init {path}: a model of {model.config.modes} modes cannot become one "
                         f"of {modes}; only a single-mode model starts a multi-mode one")
    config = replace(model.config, modes=modes, mode_decoder=mode_decoder or "heads")
    widened = ReCoG(config).to(device)
    own = widened.state_dict()
    taken = {name: value for name, value in model.state_dict().items()
             if name in own and own[name].shape == value.shape}
    widened.load_state_dict(taken, strict=False)
    return widened.train(), payload


def fit(model: ReCoG, samples: SampleSet, train_index: np.ndarray,
        val_samples: SampleSet | None,
        improved: Callable[[ReCoG, float, list], None], epochs: int, batch_size: int, lr: float,
        rng: np.random.Generator, device: str = "cpu", progress: bool = True,
        augmentation: dict | None = None, best: float = float("inf"), rank: int = 0,
        world: int = 1, mode_loss: dict | None = None) -> dict:
    """
    Run the paper's schedule over ``train_index``; call ``improved`` at each new best val ADE.

    ``val_samples`` None: no validation (the caller scores the result its own way).

    ``best`` is the validation ADE to beat (a fine-tuning passes its starting model's, so that
    an epoch that does not beat it is never taken). ``mode_loss``: ``multimodal_loss``'s
    weights (``mode_loss_of``).
    """
    from tqdm import tqdm

    wrapped = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel
        devices = None if device == "cpu" else [torch.cuda.current_device()]
        wrapped = DistributedDataParallel(model, device_ids=devices)
    augmentation = augmentation or {}
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=list(MILESTONES),
                                                    gamma=0.5)
    history, started = [], time.time()
    for epoch in range(1, epochs + 1):
        model.train()
        order = rng.permutation(train_index)[rank::world]
        # every rank runs the same number of steps (DDP needs matching collectives)
        steps = len(train_index) // world // batch_size or 1
        running, bar = 0.0, tqdm(range(steps), desc=f"epoch {epoch}/{epochs}",
                                 disable=not progress)
        for step in bar:
            index = order[step * batch_size:(step + 1) * batch_size]
            if index.size == 0:
                index = order[:batch_size]
            graph, future = make_batch(samples, index, model.config, device, rng=rng,
                                       **augmentation)
            loss = multimodal_loss(*wrapped(graph), future, **(mode_loss or {}))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            running = loss.item() if step == 0 else 0.98 * running + 0.02 * loss.item()
            bar.set_postfix(loss=f"{running:.3f}", lr=f"{optimizer.param_groups[0]['lr']:.1e}")
        rate = optimizer.param_groups[0]["lr"]
        schedule.step()
        val_ade = None if val_samples is None else most_likely_ade(model, val_samples, device)
        history.append({"epoch": epoch, "lr": rate, "train_ade": running, "val_ade": val_ade,
                        "seconds": round(time.time() - started, 1)})
        if rank == 0 and progress:
            print(json.dumps(history[-1]), flush=True)
        if val_ade is not None and val_ade < best:
            best = val_ade
            improved(model, best, history)
    return {"best_val_ade": best, "history": history, "seconds": round(time.time() - started, 1)}
