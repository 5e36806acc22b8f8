"""
A prior for a new site: the configured model fine-tuned on the samples of the sites learnt before.

What one site teaches carries over to the next (on real recordings a model fine-tuned on other
sites is 0.73x constant velocity's error at sites it never saw, the packaged model 1.03x), so a
node that starts at a site it has never seen does not start from the synthetic world alone: the
live worker builds a prior from the other sites' stored samples, and ``recog adapt --prior-from``
builds the same from ``adaptation_dir``s and INTERACTION roots.

Each source site lends its newest :data:`PER_SITE` samples, their map crops cut again from the
raster the site kept (``live.sites.SiteFolder.save_raster``). Each site's newest fifth in time
validates (Th + Tf frames apart from what trains), so a prior is judged on samples it did not
train on. It goes live only through the worker's gate (``rounds.Gate``: better than the
configured model on those samples by the margin, the reference set, the sanity cases); a prior
that fails stays out and the configured model is the start.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .live_samples import VALIDATION_SHARE
from .samples import SampleSet, select
from ..data.raster import MapRaster
from ..live.sites import SiteFolder

PER_SITE = 4000        # newest samples each source site lends
PASSES = 4.0           # over the pooled sources (2 made a weaker prior: docs/adaptation.md)
MAX_STEPS = 1500       # batches of 64 at most
BATCH = 64


def read_store(folder: SiteFolder, newest: int) -> dict[str, np.ndarray] | None:
    """Read the newest ``newest`` samples of a site's store (the site's files stay)."""
    parts, count = [], 0
    for path in reversed(folder.store_parts()):
        try:
            with np.load(path) as part:
                arrays = {key: part[key] for key in part.files}
        except (OSError, ValueError):
            continue  # a part that does not read lends nothing
        parts.append(arrays)
        count += int(arrays["target_hist"].shape[0])
        if count >= newest:
            break
    if not parts:
        return None
    merged = {k: np.concatenate([p[k] for p in reversed(parts)]) for k in parts[0]}
    n = merged["target_hist"].shape[0]
    return select(merged, np.arange(n) >= n - newest)


def time_split(frame_id: np.ndarray, th: int, tf: int, share: float = VALIDATION_SHARE
               ) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) masks: the newest ``share`` by anchor frame, Th + Tf frames apart."""
    cut = np.quantile(frame_id, 1.0 - share)
    return frame_id + tf < cut - th + 1, frame_id >= cut


def pooled_samples(sources: list[tuple[str, dict, object]], th: int, tf: int
                   ) -> tuple[SampleSet, SampleSet] | None:
    """
    (train, validation) of several sites' sample arrays, each cut in time on its own.

    ``sources``: (name, arrays of ``samples.build_recording_samples``, raster or None).
    """
    names, rasters = [], []
    parts: dict[str, list[dict]] = {"train": [], "validation": []}
    for name, arrays, raster in sources:
        if arrays is None or not arrays["target_hist"].shape[0]:
            continue
        arrays = {**arrays, "scenario_index": np.full(arrays["target_hist"].shape[0],
                                                      len(names), np.int32)}
        train, held = time_split(arrays["frame_id"].astype(np.int64), th, tf)
        if not train.any() or not held.any():
            continue
        names.append(name)
        rasters.append(raster)
        parts["train"].append(select(arrays, train))
        parts["validation"].append(select(arrays, held))
    if not names:
        return None
    out = []
    for part in ("train", "validation"):
        merged = {k: np.concatenate([p[k] for p in parts[part]]) for k in parts[part][0]}
        out.append(SampleSet.from_arrays(merged, names, rasters, {"part": f"prior {part}"}))
    return out[0], out[1]


def site_sources(root: str | Path, names: list[str], needs_map: bool,
                 per_site: int = PER_SITE) -> list[tuple[str, dict, object]]:
    """Read the source sites of an ``adaptation_dir``: (site, newest samples, raster)."""
    out = []
    for name in names:
        folder = SiteFolder(root, name)
        kept = folder.load_raster() if needs_map else None
        if needs_map and kept is None:
            continue
        raster = MapRaster(*kept) if kept is not None else None
        out.append((name, read_store(folder, per_site), raster))
    return out


def steps_for(train: int, passes: float = PASSES, max_steps: int = MAX_STEPS) -> int:
    return int(min(max_steps, max(1, np.ceil(passes * train / BATCH))))


def fine_tune(model, payload: dict, train: SampleSet, steps: int, lr: float,
              rng: np.random.Generator, augmentation: dict | None = None, rank: int = 0,
              world: int = 1):
    """
    Return a copy of ``model`` fine-tuned ``steps`` batches on ``train`` (as live rounds do).

    Under ``torchrun`` (``world`` ranks) each rank takes its share of the same batches, so the
    samples seen and the steps of the optimiser's schedule are those of one process.
    """
    import copy
    from .batches import augmentation_of
    from .train import fit, mode_loss_of
    candidate = copy.deepcopy(model).train()
    index = rng.permutation(np.resize(np.arange(len(train)), steps * BATCH))
    fit(candidate, train, index, None, lambda *_: None, 1, BATCH, lr, rng, progress=False,
        augmentation=augmentation if augmentation is not None else augmentation_of(payload),
        mode_loss=mode_loss_of(payload), rank=rank, world=world)
    return candidate.eval()


def train_prior(model, payload: dict, pooled: tuple[SampleSet, SampleSet], gate, lr: float,
                rng: np.random.Generator, augmentation: dict | None = None, rank: int = 0,
                world: int = 1):
    """
    Fine-tune ``model`` on the pooled sources and judge it by ``gate`` against ``model``.

    One recipe for the live worker's prior and ``recog adapt --prior-from``'s (which runs it
    on ``world`` ranks under ``torchrun``; every rank judges the same weights). Returns the
    candidate, the gate's refusal (None: accepted) and its figures.
    """
    from .acceptance import validation_scores
    train, validation = pooled
    model.eval()
    before = validation_scores(model, validation)
    candidate = fine_tune(model, payload, train, steps_for(len(train)), lr, rng, augmentation,
                          rank, world)
    refused, figures = gate.refusal(candidate, validation_scores(candidate, validation), before)
    return candidate, refused, figures
