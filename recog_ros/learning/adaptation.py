"""
``recog adapt``: a site model, fine-tuned from a checkpoint on a site's own recordings.

A model that has seen a site's own traffic predicts it far better than one trained elsewhere
(docs/adaptation.md measures it), and a few minutes of that traffic are enough. The recordings come
from an INTERACTION root (every recording of the chosen scenarios) or from a bag of the node's
topics. Samples are built by :func:`samples.build_recording_samples`, the code of
``recog dataset``, at the checkpoint's Th and Tf.

Each recording is cut in time, never at random (neighbouring anchor frames share most of their
frames, so a random split scores the model on what it trained on): the first part trains, the
slice after it picks the epoch, and the last part is held out and scored before and after, next
to constant velocity. The starting model counts as epoch 0, so a fine-tuning that does not beat
it on the validation slice keeps it: the epoch of the best most likely mode is kept only if it
passes the live worker's rule against the start (``acceptance.accept_scores``, no margin: for
K > 1 its modes' brier-minFDE better too). The cuts leave Th + Tf frames apart, so no sample of one
part shares a frame with a sample of another.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import time

import numpy as np

from .acceptance import accept_scores, validation_scores
from .batches import augmentation_of
from .evaluate import displacement_metrics, sample_cv
from .samples import build_recording_samples, SampleSet, select
from .train import fit, initial_model, mode_loss_of
from ..common.errors import RecogError
from ..common.frames import STEP_S
from ..data.interaction import InteractionRoot, read_lanelet_map, Tracks
from ..data.raster import MapRaster
from ..live.protocol import writable_folder
from ..model.checkpoint import PACKAGED, PACKAGED_NO_MAP, save_checkpoint

HELD_OUT_SHARE = 0.2     # the last fifth of each recording: scored, never trained on
EPOCH_CHOICE_SHARE = 0.1  # the tenth before it: picks the epoch (not the live rounds' share)
EPOCHS = 4
LEARNING_RATE = 3e-4     # a third of the paper's first rate: the start is a trained model
STRIDE_S = 0.5           # between anchor frames, as the packaged models' training set
SLICES = ("train", "validation", "held_out")


@dataclass
class SiteRecording:
    """One recording of a site, with the raster of its map (None: the site has no map)."""

    scenario: str
    name: str
    tracks: Tracks
    raster: MapRaster | None


def root_recordings(root: str | Path, scenarios: list[str] | None = None
                    ) -> list[SiteRecording]:
    """Every recording of the chosen scenarios of an INTERACTION root (default: all)."""
    interaction = InteractionRoot(root)
    known = interaction.scenarios()
    names = scenarios or known
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise RecogError(f"{root}: unknown scenario(s) {unknown}; found {known}")
    out = []
    for scenario in names:
        raster = MapRaster.from_lanelet_map(read_lanelet_map(interaction.map_path(scenario)))
        out += [SiteRecording(scenario, recording.name, tracks, raster)
                for recording, tracks in interaction.load(scenario)]
    return out


def bag_recordings(bag: str | Path) -> list[SiteRecording]:
    """Read the tracks of a bag of the node's topics, with its map if it carries one."""
    from ..data.bag import read_bag
    tracks, raster = read_bag(bag)
    if len(tracks) == 0:
        raise RecogError(f"{bag}: no tracked object in the bag (topic /tracking/objects)")
    return [SiteRecording(Path(bag).name, str(bag), tracks, raster)]


def time_slices(frame_id: np.ndarray, first: int, last: int, th: int, tf: int,
                held_out: float = HELD_OUT_SHARE, validation: float = EPOCH_CHOICE_SHARE
                ) -> dict[str, np.ndarray]:
    """
    Masks of the samples (by anchor frame) in each part of one recording of frames first..last.

    A sample covers frames t - th + 1 .. t + tf; each part keeps the samples wholly inside it.
    """
    span = last - first + 1
    cut_val = first + int(round((1.0 - held_out - validation) * span))
    cut_held = first + int(round((1.0 - held_out) * span))
    start, end = frame_id - th + 1, frame_id + tf
    return {"train": end < cut_val,
            "validation": (start >= cut_val) & (end < cut_held),
            "held_out": start >= cut_held}


def site_samples(recordings: list[SiteRecording], th: int, tf: int, stride_s: float = STRIDE_S,
                 held_out: float = HELD_OUT_SHARE, validation: float = EPOCH_CHOICE_SHARE
                 ) -> dict[str, SampleSet]:
    """Build the three parts' samples of every recording (see the module)."""
    scenarios, rasters = [], []
    parts: dict[str, list[dict]] = {name: [] for name in SLICES}
    stride_frames = max(int(round(stride_s / STEP_S)), 1)
    for recording in recordings:
        if recording.scenario not in scenarios:
            scenarios.append(recording.scenario)
            rasters.append(recording.raster)
        arrays = build_recording_samples(recording.tracks, th, tf, stride_frames)
        if not arrays["target_hist"].shape[0]:
            continue
        arrays["scenario_index"] = np.full(arrays["target_hist"].shape[0],
                                           scenarios.index(recording.scenario), np.int32)
        frames = recording.tracks.frame_id
        masks = time_slices(arrays["frame_id"], int(frames.min()), int(frames.max()), th, tf,
                            held_out, validation)
        for name, mask in masks.items():
            if mask.any():
                parts[name].append(select(arrays, mask))
    names = ", ".join(r.name for r in recordings)
    out = {}
    for name in SLICES:
        if not parts[name]:
            raise RecogError(f"{names}: no sample with {th} history and {tf} future frames in "
                             f"the {name.replace('_', '-')} part (the last "
                             f"{held_out:.0%} of each recording is held out and the "
                             f"{validation:.0%} before it validates): the recordings are too "
                             f"short or have no vehicle tracked for {(th + tf) * STEP_S:g} s")
        merged = {k: np.concatenate([p[k] for p in parts[name]]) for k in parts[name][0]}
        out[name] = SampleSet.from_arrays(merged, scenarios, rasters,
                                          {"th": th, "tf": tf, "stride_s": stride_s,
                                           "part": name})
    return out


def check_writable(out: Path) -> None:
    """Refuse an --out that cannot be written before any work is done (one line, the reason)."""
    if out.is_dir():
        raise RecogError(f"--out {out}: is a folder; name the checkpoint file to write")
    writable_folder(out.parent, f"--out {out}")


def cv_ade(samples: SampleSet) -> float:
    return displacement_metrics(sample_cv(samples), samples.future)["ADE"]


def adapt(recordings: list[SiteRecording], out: Path, init: Path | None = None,
          epochs: int = EPOCHS, lr: float = LEARNING_RATE, batch_size: int = 64, seed: int = 0,
          stride_s: float = STRIDE_S, held_out: float = HELD_OUT_SHARE, progress: bool = True
          ) -> dict:
    """Fine-tune ``init`` (default: the packaged model) on the recordings; write ``out``."""
    import torch

    out = Path(out)
    check_writable(out)
    has_map = all(r.raster is not None for r in recordings)
    if init is None:
        init = PACKAGED if has_map else PACKAGED_NO_MAP
    model, payload = initial_model(init)
    config = model.config
    if config.variant == "GH" and not has_map:
        missing = ", ".join(r.name for r in recordings if r.raster is None)
        raise RecogError(f"{missing}: no map, and {init} is a map model (GH); pass --init with a "
                         "GR checkpoint, or record the map topic too")
    started = time.time()
    parts = site_samples(recordings, config.th, config.tf, stride_s, held_out)
    train, validation, held = parts["train"], parts["validation"], parts["held_out"]
    torch.manual_seed(seed)
    start = validation_scores(model.eval(), validation)
    held_before = validation_scores(model, held)  # scored as the slices are

    def weights() -> dict:
        return {k: v.detach().clone() for k, v in model.state_dict().items()}

    initial = weights()
    kept = {"state": initial, "epoch": 0}  # the start, until an epoch beats it

    def improved(model, best, history) -> None:
        kept.update(state=weights(), epoch=history[-1]["epoch"])

    augmentation = augmentation_of(payload)  # the starting model's, and its loss
    mode_loss = mode_loss_of(payload)
    result = fit(model, train, np.arange(len(train)), validation, improved, epochs, batch_size,
                 lr, np.random.default_rng(seed), progress=progress, augmentation=augmentation,
                 best=start["ade"], mode_loss=mode_loss)
    model.load_state_dict(kept["state"])
    model.eval()
    chosen = validation_scores(model, validation)
    if kept["epoch"] and not accept_scores(chosen, start, margin=0.0):
        # the best epoch's most likely mode, at the cost of the modes: the start stays
        model.load_state_dict(initial)
        kept["epoch"], chosen = 0, start
    calibration = recalibrate(model, validation) if kept["epoch"] else None
    held_after = validation_scores(model, held)
    report = {"checkpoint": str(out), "init": str(init), "variant": config.variant,
              "site": sorted({r.scenario for r in recordings}),
              "recordings": [r.name for r in recordings],
              "samples": {name: len(parts[name]) for name in SLICES},
              "epochs": epochs, "lr": lr, "chosen_epoch": kept["epoch"],
              "held_out_cv_ade_m": cv_ade(held),
              "held_out_ade_before_m": held_before["ade"],
              "held_out_ade_after_m": held_after["ade"],
              "validation_ade_before_m": start["ade"],
              "validation_ade_after_m": chosen["ade"],
              **({"validation_brier_min_fde_before_m": start["brier_min_fde"],
                  "validation_brier_min_fde_after_m": chosen["brier_min_fde"],
                  "held_out_ece_before": held_before["ece"],
                  "held_out_ece_after": held_after["ece"]}
                 if "brier_min_fde" in start else {}),
              **({"calibration": calibration} if calibration else {}),
              "history": result["history"], "seconds": round(time.time() - started, 1)}
    summary = {k: report[k] for k in ("init", "site", "recordings", "samples", "epochs", "lr",
                                      "chosen_epoch")}
    save_checkpoint(out, model, {**summary, **augmentation,
                                 "top_mode_weight": mode_loss["top_weight"],
                                 "endpoint_weight": mode_loss["endpoint_weight"],
                                 "output": config.output,
                                 "stride_s": stride_s, "held_out_share": held_out},
                    {k: v for k, v in report.items() if k.endswith("_m") or "_ece_" in k}
                    | {"history": result["history"]})
    return report


def recalibrate(model, validation: SampleSet) -> dict | None:
    """
    Fit a fine-tuned K-mode model's temperature on the validation slice; keep it if it helps.

    A few epochs keep the start's temperature honest, more do not (docs/adaptation.md: eight
    epochs on one site doubled the top mode's calibration error on the held-out slice), so the
    temperature is fitted again on the slice that picked the epoch, never on the held-out one.
    None for a single-path model; otherwise the fit, and whether it was kept.
    """
    from dataclasses import replace

    from .calibration import calibrate
    if model.config.modes == 1:
        return None
    record = calibrate(model, validation)
    record["kept"] = bool(record["ece_after"] < record["ece_before"])
    if record["kept"]:
        model.config = replace(model.config, mode_temperature=record["temperature"])
    return record
