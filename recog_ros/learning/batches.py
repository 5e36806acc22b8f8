"""
Training batches: the samples of one step as a graph batch, with the training augmentations.

``recog train``, ``recog adapt``, the prior and the live rounds all make their batches here, so
an augmentation a checkpoint was trained with (``augmentation_of``) means the same in each.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from .samples import SampleSet
from ..common.frames import step_offsets, STEP_S
from ..model.graph import build_graph_batch
from ..model.network import ModelConfig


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


AUGMENTATIONS = ("map_dropout", "neighbour_dropout", "standing_share",
                 "cruise_share")  # recog train's


def augmentation_of(payload: dict) -> dict[str, float]:
    """Return the augmentations a checkpoint was trained with (``make_batch``'s; 0 if unset)."""
    summary = payload.get("data_summary", {})
    return {name: float(summary.get(name, 0.0)) for name in AUGMENTATIONS}
