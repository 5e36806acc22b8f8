"""
One tick's model targets through the model: one batched forward pass per shard of the targets.

Each target's graph holds its own neighbours and map node, so contiguous shards of the targets
are independent; on a multi-core CPU each shard runs in its own thread (``inference_threads``),
shard 0 on the calling thread. CUDA runs one forward pass.

Each shard makes its own targets' inputs in its thread: their vehicle rows in the target frames
(``vehicle_rows.PendingHistories``) and, when the map patches come as :class:`PendingCrops`, their
crops, as lit-pixel lists where the runner reads those (``accel.runner.PreparedModel``) and the
map is sparse enough, else as dense arrays.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import time

import numpy as np
import torch

from .vehicle_rows import PendingHistories
from ..accel.runner import PreparedModel, ReferenceModel, STAGES
from ..common.frames import neighbours, PATCH_PX
from ..common.lit_patches import LitPatches
from ..data.raster import MapRaster
from ..model.graph import graph_batch, star_graph
from ..model.modes import ranked_modes
from ..model.network import INPUT_DIMS

MIN_TARGETS_PER_SHARD = 8  # smaller shards cost more in thread hand-over than they save
#: what ``ShardedForward.last_stages`` times of shard 0: its inputs, then the runner's stages
SHARD_STAGES = ("shard_inputs_ms",) + STAGES


class PendingCrops:
    """
    The targets' map patches, cropped for a slice of the targets when a shard takes it.

    Where ``runner`` reads ``LitPatches`` (``reads_listed_patches``), a slice is its lit-pixel
    lists, or its dense crops where too many pixels are lit. Otherwise a slice is dense crops.
    """

    def __init__(self, raster: MapRaster, matrices: np.ndarray, runner):
        self.raster = raster
        self.matrices = matrices
        self.listed = getattr(runner, "reads_listed_patches", False)

    def __len__(self) -> int:
        return len(self.matrices)

    def __getitem__(self, part: slice) -> np.ndarray | LitPatches:
        matrices = self.matrices[part]
        listed = self.raster.lit_crops(matrices) if self.listed else None
        return listed if listed is not None else self.raster.warp(matrices)


def target_inputs(runner, history: np.ndarray, valid: np.ndarray, heading: np.ndarray,
                  targets: np.ndarray, raster: MapRaster | None, radius_m: float, timer
                  ) -> tuple[PendingHistories, PendingCrops | np.ndarray | None]:
    """
    Make the targets' vehicle rows and map patches pending: each shard makes its own.

    ``history`` (S, Th, 5) and ``valid`` are every object's resampled states, ``heading`` their
    frames, ``targets`` the model's rows; neighbours are the objects present within ``radius_m``.
    A map model without a map gets empty patches. ``timer`` (``stage_timer.StageTimer``) times
    the graph and the map stages.
    """
    with timer.stage("graph"):
        present = np.flatnonzero(valid[:, -1])
        current = history[:, -1, :2]
        rows, counts = neighbours(current[present], np.searchsorted(present, targets), radius_m)
        origin, target_heading = current[targets], heading[targets]
        histories = PendingHistories(history, valid, targets, present[rows], counts, origin,
                                     target_heading)
    with timer.stage("map"):
        patches = None
        if runner.config.variant == "GH":
            patches = (PendingCrops(raster, raster.warp_matrices(
                           origin[:, 0], origin[:, 1], target_heading), runner)
                       if raster is not None
                       else np.zeros((targets.size, PATCH_PX, PATCH_PX), np.float32))
    return histories, patches


class ShardedForward:
    """
    Every target's modes, the targets cut into per-thread shards.

    (B, K, Tf, 2) paths in each target's frame, most likely first, and (B, K) probabilities.
    """

    def __init__(self, device: str = "cpu", threads: int = 1):
        self.device = device
        self.threads = max(1, int(threads)) if torch.device(device).type == "cpu" else 1
        self._pool = (ThreadPoolExecutor(self.threads - 1, thread_name_prefix="recog_forward")
                      if self.threads > 1 else None)
        #: (targets, vehicle rows) of each shard of the last call (the bench's floor)
        self.last_shards: list[tuple[int, int]] = []
        #: milliseconds of shard 0's stages in the last call: its inputs (vehicle rows, crops,
        #: graph) and the runner's own stages where it times them (``PreparedModel.stage_ms``)
        self.last_stages: dict[str, float] = {}

    def close(self) -> None:
        """Stop the inference threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
            self.threads = 1

    def shard_bounds(self, targets: int) -> np.ndarray:
        """(shards + 1,) the first target of each shard, then ``targets``."""
        shards = max(1, min(self.threads, targets // MIN_TARGETS_PER_SHARD))
        return np.linspace(0, targets, shards + 1).round().astype(np.int64)

    def __call__(self, histories: PendingHistories, patches: np.ndarray | PendingCrops | None,
                 runner: PreparedModel | ReferenceModel) -> tuple[np.ndarray, np.ndarray]:
        """Run ``runner`` over the targets, shard by shard."""
        config = runner.config
        bounds = self.shard_bounds(len(histories))
        shards = len(bounds) - 1
        with_neighbours = config.variant != "R"
        # the few parts the compiled graph part reads, or the whole PyG batch
        build = star_graph if getattr(runner, "reads_star_graph", False) else graph_batch
        shapes = [(0, 0)] * shards

        def forward(k: int) -> tuple[np.ndarray, np.ndarray]:
            started = time.perf_counter()
            lo, hi = bounds[k], bounds[k + 1]
            rows, counts = histories.rows(lo, hi, INPUT_DIMS[config.inputs], with_neighbours)
            shapes[k] = (int(hi - lo), len(rows))
            graph = build(config, rows, counts, None if patches is None else patches[lo:hi],
                          self.device)
            inputs_ms = (time.perf_counter() - started) * 1e3
            paths, probabilities = ranked_modes(*runner(graph), config.mode_temperature)
            if k == 0:
                self.last_stages = {SHARD_STAGES[0]: inputs_ms,
                                    **getattr(runner, "stage_ms", dict)()}
            return paths.cpu().numpy(), probabilities.cpu().numpy()

        self.last_shards = shapes
        if shards == 1:
            return forward(0)
        others = [self._pool.submit(forward, k) for k in range(1, shards)]
        parts = [forward(0)] + [future.result() for future in others]
        return (np.concatenate([part[0] for part in parts]),
                np.concatenate([part[1] for part in parts]))
