"""
Start-up of a predictor: checkpoint, no-map model, inference threads, warm-up, in one place.

The node (``ros.node``), the bench (``tools.bench``) and every other caller that needs a
:class:`core.Predictor` as the node runs it get it from :func:`start_predictor`, so that they
all predict with the same models, threads and warmed-up kernels.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .core import Predictor
from .forward import MIN_TARGETS_PER_SHARD, PendingCrops
from .history import HistoryBuffers
from .input_clock import InputClock
from .models import TickModels
from .parameters import Settings
from .runtime import configure_inference_threads
from .vehicle_rows import PendingHistories
from ..common.frames import PATCH_PX, RESOLUTION_M, STEP_NS
from ..data.raster import MapRaster
from ..model.checkpoint import load_checkpoint, packaged_no_map
from ..model.fit import fit_problem, NO_MAP_MODEL
from ..model.network import ReCoG


@dataclass
class Startup:
    """A started predictor, the models it runs, and what its start-up has to say (the log)."""

    predictor: Predictor
    models: TickModels
    info: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def no_map_model(model: ReCoG, settings: Settings) -> tuple[ReCoG | None, str | None]:
    """
    Load the model that predicts while there is no map, or say why there is none.

    ``no_map_checkpoint`` empty means the packaged GR model where it fits the main model's
    Th and Tf (a custom GH checkpoint of other sizes then runs on an empty map, with a warning),
    of the main model's K where such a GR is packaged (``checkpoint.packaged_no_map``).
    """
    if model.config.variant != "GH" or settings.no_map_checkpoint == "none":
        return None, None
    if settings.no_map_checkpoint:
        return load_checkpoint(settings.no_map_checkpoint, settings.device)[0], None
    packaged, _ = load_checkpoint(packaged_no_map(model.config.modes), settings.device)
    problem = fit_problem(NO_MAP_MODEL, packaged.config, model.config, "this checkpoint")
    if problem is not None:
        return None, (f"packaged: {problem}; without a map the GH model runs on an empty map "
                      "(set no_map_checkpoint)")
    return packaged, None


def start_predictor(settings: Settings, raster: MapRaster | None = None,
                    model: ReCoG | None = None, engine: str | None = None,
                    configure_threads: bool = True, clock: InputClock | None = None) -> Startup:
    """
    Build the predictor the node runs for ``settings``, warmed up.

    ``model`` (default: ``settings.checkpoint``, empty = the packaged one) and ``engine``
    (default: ``settings.engine``) may be given, as the bench does. ``configure_threads`` False
    leaves torch's intra-op thread count as the caller set it. ``clock`` is the input clock the
    node shares with the predictor (default: the predictor's own).
    """
    if model is None:
        model, _ = load_checkpoint(settings.checkpoint or None, settings.device)
    other, note = no_map_model(model, settings)
    startup_warnings = [note] if note else []
    if settings.device != "cpu":
        threads, threads_line = 1, f"inference: one forward pass per tick on {settings.device}"
    elif configure_threads:
        threads, threads_line = configure_inference_threads(settings.inference_threads)
    else:
        threads = settings.inference_threads or 1
        threads_line = f"inference: {threads} thread(s)"
    predictor = Predictor(model, raster, settings, threads=threads, no_map_model=other,
                          engine=engine, clock=clock)
    warm_up(predictor)  # the first forward pass allocates and compiles: not on the first tick
    models = predictor.models
    if models.engine_note:
        startup_warnings.append(models.engine_note)
    return Startup(predictor, models, [models.describe(), threads_line], startup_warnings)


def warm_up(predictor: Predictor) -> None:
    """
    Run throw-away forward passes in every inference thread of ``predictor``.

    Lazy allocations, per-thread start-up and Numba's compilation of the kernels (vehicle
    rows, map, graph part, resampling) then do not land on the first tick: the patches come
    both ways the ticks may take them (as lit-pixel lists, and dense when a map is too lit
    for those).
    """
    c = predictor.config
    forward, models = predictor.sharded, predictor.models
    targets = MIN_TARGETS_PER_SHARD * forward.threads
    rows = np.arange(targets)
    histories = PendingHistories(np.zeros((targets, c.th, 5)), np.ones((targets, c.th), bool),
                                 rows, rows, np.ones(targets, np.int64),
                                 np.zeros((targets, 2)), np.zeros(targets))
    if c.variant == "GH":  # a raster with one lit row
        image = np.zeros((2 * PATCH_PX, 2 * PATCH_PX), np.float32)
        image[PATCH_PX] = 1.0
        raster = MapRaster(image, 0.0, 2 * PATCH_PX * RESOLUTION_M)
        centre = np.full(targets, PATCH_PX * RESOLUTION_M)
        matrices = raster.warp_matrices(centre, centre, 0.0 * centre)
        forward(histories, PendingCrops(raster, matrices, models.main), models.main)
        forward(histories, raster.warp(matrices), models.main)
    else:
        forward(histories, None, models.main)
    if models.no_map is not None:
        forward(histories, None, models.no_map)
    # and the compiled resampling (history and scoring), on an empty history
    HistoryBuffers(capacity=predictor.buffers.capacity).resample(
        np.zeros(0, np.int64), np.zeros(1, np.int64), extrapolate_ns=STEP_NS)
