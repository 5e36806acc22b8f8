"""
``recog train``: the paper's schedule (Adam 1e-3 halved after epochs 1, 2, 4, 6; ADE loss).

One process on CPU by default; under ``torchrun`` it runs DistributedDataParallel (gloo on CPU,
nccl on CUDA), each rank on its share of the samples, rank 0 writing the best-on-val checkpoint.
"""
from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
import json
import os
from pathlib import Path
import time
from typing import Callable

import numpy as np
import torch

from .samples import is_validation_recording, SampleSet
from ..accel.predict import most_likely_ade
from ..common.errors import RecogError
from ..common.frames import step_offsets, STEP_S
from ..model.checkpoint import save_checkpoint
from ..model.fit import check_samples
from ..model.graph import build_graph_batch
from ..model.loss import multimodal_loss
from ..model.network import ModelConfig, ReCoG

MILESTONES = (1, 2, 4, 6)
LEARNING_RATE = 1e-3  # the paper's, from scratch


def make_batch(samples: SampleSet, index: np.ndarray, config: ModelConfig, device="cpu",
               map_dropout: float = 0.0, rng: np.random.Generator | None = None,
               neighbour_dropout: float = 0.0, standing_share: float = 0.0,
               cruise_share: float = 0.0):
    """
    (graph batch, future tensor) of the chosen samples.

    Four augmentations, for training only. ``map_dropout`` blanks that share of the map
    patches: the map node then carries no road, so the model learns to predict from the vehicles
    alone where the map says little, instead of reading roads into an empty or unfamiliar patch.
    ``neighbour_dropout`` removes every neighbour of that share of the targets: a vehicle alone
    (or one whose neighbours the tracker missed) is rare in the scenes, and without it the model
    has next to no examples of how a lone car moves. ``standing_share`` turns that share of the
    targets into a car that stood where the target is for the whole history, alone, and stays:
    in the scenes a lone standing car waits at a junction and then drives off, so without it the
    model starts a car that stands on an open road with nothing to wait for. ``cruise_share``
    turns that share into a lone car cruising in the lane of a straight road at a speed between 2
    and 16 m/s, and keeping it: live adaptation adds it, so that a site where cars slow before
    every entry does not teach the model that a lone car on an open road slows.
    """
    rng = rng if rng is not None else np.random.default_rng()
    hist, _, counts = samples.neighbours_of(index)
    target_hist, future = samples.target_hist[index], samples.future[index]
    alone = np.zeros(len(index), bool)
    if neighbour_dropout > 0:
        alone |= rng.uniform(size=len(index)) < neighbour_dropout
    if standing_share > 0:
        standing = rng.uniform(size=len(index)) < standing_share
        target_hist, future = target_hist.copy(), future.copy()
        target_hist[standing] = 0.0  # the target's own frame: at the origin, at rest
        future[standing] = 0.0
        alone |= standing
    cruising = np.zeros(len(index), bool)
    if cruise_share > 0:
        cruising = rng.uniform(size=len(index)) < cruise_share
        target_hist, future = cruise(target_hist, future, cruising, rng)
        alone |= cruising
    if alone.any() and counts.size:
        hist = hist[~np.repeat(alone, counts)]
        counts = np.where(alone, 0, counts)
    patches = samples.map_crops(index) if config.variant == "GH" else None
    if patches is not None and map_dropout > 0:
        patches[rng.uniform(size=len(index)) < map_dropout] = 0.0
    if patches is not None and cruising.any():
        patches[cruising] = straight_road_patch()
    graph = build_graph_batch(config, target_hist, hist, counts, patches, device)
    return graph, torch.from_numpy(future).to(device)


def cruise(target_hist: np.ndarray, future: np.ndarray, chosen: np.ndarray, rng):
    """Make the chosen targets lone cars cruising along +x at a speed drawn in 2-16 m/s."""
    if not chosen.any():
        return target_hist, future
    target_hist, future = target_hist.copy(), future.copy()
    speed = rng.uniform(2.0, 16.0, size=int(chosen.sum()))[:, None]
    th = target_hist.shape[1]
    target_hist[chosen] = 0.0
    target_hist[chosen, :, 0] = speed * (np.arange(th) - (th - 1)) * STEP_S
    target_hist[chosen, :, 2] = speed
    future[chosen] = 0.0
    future[chosen, :, 0] = speed * step_offsets(future.shape[1])
    return target_hist, future


@lru_cache(maxsize=1)
def straight_road_patch() -> np.ndarray:
    """Return the map patch of a car in the lane of ``sanity.straight_road_raster``, heading +x."""
    from .sanity import LANE_Y, straight_road_raster
    return straight_road_raster().crops(np.zeros(1), np.full(1, LANE_Y), np.zeros(1))[0]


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


def rank_and_world() -> tuple[int, int]:
    """Return this process's rank and the number of ranks (torchrun's; 0 and 1 without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return rank, world


def join_process_group(device: str) -> bool:
    """
    Join torchrun's process group unless this process has joined it; say whether this call did.

    A staged training joins once for all its stages: a group joined again after it was left
    reads the first group's addresses from torchrun's store and fails to connect (seen under
    load), so the caller that joined is the one that leaves.
    """
    _, world = rank_and_world()
    if world == 1:
        return False
    import torch.distributed as dist
    if dist.is_initialized():
        return False
    dist.init_process_group("nccl" if device == "cuda" else "gloo")
    if device == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True


def leave_process_group(joined: bool) -> None:
    """Wait until every rank is here (rank 0's checkpoint is written); leave if ``joined``."""
    if rank_and_world()[1] == 1:
        return
    import torch.distributed as dist
    dist.barrier()
    if joined:
        dist.destroy_process_group()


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


#: ``recog train --modes K`` (K > 1) by default: one path first, then these stages, each from the
#: last one's best epoch, each with its own Adam and schedule. The packaged six-mode GH is this
#: default run from the packaged GH (``make model-modes``). Modes trained from scratch as each
#: other's alternatives give a most likely mode worse than one path's, because the mode scored
#: likeliest is one branch, not the average one path learns; started from one path it keeps that
#: path's quality (docs/model.md measures both). The first stage learns the modes apart with the
#: most likely mode's ADE in the loss; the second ends them apart (the end point in the winner's
#: error) and keeps lone cruising cars at their speed; the third, short and slow, weighs the most
#: likely mode twice.
MODE_STAGES = (
    {"epochs": 4, "lr": 1e-3, "top_mode_weight": 1.0, "endpoint_weight": 0.0,
     "cruise_share": 0.0},
    {"epochs": 3, "lr": 5e-4, "top_mode_weight": 1.0, "endpoint_weight": 1.0,
     "cruise_share": 0.05},
    {"epochs": 1, "lr": 1.25e-4, "top_mode_weight": 2.0, "endpoint_weight": 1.0,
     "cruise_share": 0.05},
)


def stage_path(out: Path, stage: str) -> Path:
    """Return where a staged training keeps a stage's checkpoint: beside ``out``, named by it."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{stage}{out.suffix}")


def train_in_stages(data: Path, out: Path, config: ModelConfig | None, epochs: int | None,
                    init: Path | None = None, lr: float = LEARNING_RATE,
                    modes: int | None = None, mode_decoder: str | None = None,
                    **common) -> dict:
    """
    Train a K-mode model as ``MODE_STAGES`` say: one path, then the mode stages, then calibrate.

    From scratch (``config`` of K > 1, ``init`` None) the one path trains first for ``epochs``
    at ``lr`` into ``stage_path(out, "one_path")``: it is a single-path model trained on the
    same data, the one to compare the modes with. From ``init``, a single-path checkpoint, the
    stages start from it (``modes`` K). Each stage is one ``train`` call, as the same commands
    run by hand would be (so it is reproduced by them), into ``stage_path(out, "stageN")``; the
    last writes ``out``. ``common``: ``train``'s other arguments, the same for every stage.
    """
    stages, joined = [], join_process_group(common.get("device", "cpu"))
    if init is None:
        init = stage_path(out, "one_path")
        stages.append(train(data, init, replace(config, modes=1), epochs, init=None, lr=lr,
                            **common))
        modes, mode_decoder = config.modes, config.mode_decoder
    for number, stage in enumerate(MODE_STAGES, start=1):
        settings = dict(stage)
        stage_epochs, stage_lr = settings.pop("epochs"), settings.pop("lr")
        target = out if number == len(MODE_STAGES) else stage_path(out, f"stage{number}")
        widening = number == 1
        stages.append(train(data, target, None, stage_epochs, init=init, lr=stage_lr,
                            modes=modes if widening else None,
                            mode_decoder=mode_decoder if widening else None,
                            **settings, **common))
        if not Path(target).is_file():
            raise RecogError(f"stage {number} of the K-mode training wrote no checkpoint "
                             f"({target}): its validation ADE was never finite")
        init = target
    leave_process_group(joined)
    return {**stages[-1], "stages": stages}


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


AUGMENTATIONS = ("map_dropout", "neighbour_dropout", "standing_share",
                 "cruise_share")  # recog train's


def augmentation_of(payload: dict) -> dict[str, float]:
    """Return the augmentations a checkpoint was trained with (``make_batch``'s; 0 if unset)."""
    summary = payload.get("data_summary", {})
    return {name: float(summary.get(name, 0.0)) for name in AUGMENTATIONS}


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
