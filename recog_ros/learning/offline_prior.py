"""
``recog adapt --prior-from``: the node's prior built offline, from many sites at once.

The same prior a live worker builds (``learning.prior``, held to ``rounds.Gate``), from the
sites of one or several ``adaptation_dir``s (of several nodes or vehicles) and the recordings
of INTERACTION roots; under ``torchrun`` as DistributedDataParallel, rank 0 writing.
"""
from __future__ import annotations

from pathlib import Path
import time

import numpy as np

from .adaptation import check_writable, cv_ade, LEARNING_RATE, SiteRecording, STRIDE_S
from .samples import build_recording_samples, select
from .train import initial_model
from ..common.errors import RecogError
from ..common.frames import STEP_S
from ..model.checkpoint import PACKAGED, save_checkpoint


def adaptation_dir_sources(dirs: list[Path], needs_map: bool) -> list[tuple[str, dict, object]]:
    """Read the sites of ``adaptation_dir``s (several nodes or vehicles) as prior sources."""
    from .prior import site_sources
    from ..live.sites import adaptation_root, sites
    out = []
    for folder in dirs:
        root = adaptation_root(str(folder))
        if not root.is_dir():
            raise RecogError(f"--prior-from {folder}: no such folder")
        names = [site.site for site in sites(root) if site.store_parts()]
        out += [(f"{folder}:{name}", arrays, raster)
                for name, arrays, raster in site_sources(root, names, needs_map)]
    return out


def recording_sources(recordings: list[SiteRecording], th: int, tf: int, stride_s: float
                      ) -> list[tuple[str, dict, object]]:
    """Each recording of a root as a prior source of its own (its frames cut in time alone)."""
    stride_frames = max(int(round(stride_s / STEP_S)), 1)
    return [(f"{r.scenario}:{r.name}", build_recording_samples(r.tracks, th, tf, stride_frames),
             r.raster) for r in recordings]


def adapt_prior(dirs: list[Path], recordings: list[SiteRecording], out: Path,
                init: Path | None = None, lr: float = LEARNING_RATE, seed: int = 0,
                stride_s: float = STRIDE_S) -> dict:
    """
    Build the node's prior offline: ``init`` fine-tuned on the pooled samples of many sites.

    The same prior the live worker builds (``learning.prior``, gated by ``rounds.Gate``), from
    the sites of one or several ``adaptation_dir``s and the recordings of INTERACTION roots:
    each source lends its newest ``prior.PER_SITE`` samples and validates on its newest fifth.
    ``out`` is written only when the prior passes the gate; the report says either way.
    """
    from .distributed import join_process_group, leave_process_group, rank_and_world
    out = Path(out)
    check_writable(out)
    joined = join_process_group("cpu")  # under torchrun: DDP, rank 0 writes
    try:
        return _adapt_prior(dirs, recordings, out, init, lr, seed, stride_s, *rank_and_world())
    finally:
        leave_process_group(joined)


def _adapt_prior(dirs, recordings, out: Path, init, lr: float, seed: int, stride_s: float,
                 rank: int, world: int) -> dict:
    """:func:`adapt_prior` on one rank of ``world`` (every rank gates; rank 0 writes)."""
    from .rounds import Gate
    from .prior import PER_SITE, pooled_samples, steps_for, train_prior
    from .reference import load_reference
    model, payload = initial_model(init or PACKAGED)
    config = model.config
    needs_map = config.variant == "GH"
    sources = adaptation_dir_sources(dirs, needs_map)
    if recordings:
        if needs_map and any(r.raster is None for r in recordings):
            raise RecogError("a map model (GH) needs the recordings' maps; pass --init with a GR")
        for name, arrays, raster in recording_sources(recordings, config.th, config.tf,
                                                      stride_s):
            n = arrays["target_hist"].shape[0]  # the newest PER_SITE, as a site lends them
            sources.append((name, select(arrays, np.arange(n) >= n - PER_SITE), raster))
    pooled = pooled_samples(sources, config.th, config.tf)
    if pooled is None:
        raise RecogError("no source with samples both to train on and to validate on "
                         f"({len(sources)} sources; a map model uses only sites whose raster "
                         "is kept)")
    train, validation = pooled
    started = time.time()
    gate = Gate(model, model, reference=load_reference(config.th, config.tf))
    candidate, refused, figures = train_prior(model, payload, pooled, gate, lr,
                                              np.random.default_rng(seed), rank=rank,
                                              world=world)
    report = {"checkpoint": str(out) if refused is None else None, "init": str(init or PACKAGED),
              "variant": config.variant, "sources": list(train.scenarios),
              "samples": {"train": len(train), "validation": len(validation)},
              "steps": steps_for(len(train)), "world_size": world, "lr": lr,
              "refused": refused,
              "validation_cv_ade_m": cv_ade(validation),
              **{k: v for k, v in figures.items() if k != "broken"},
              "seconds": round(time.time() - started, 1)}
    if refused is None and rank == 0:
        save_checkpoint(out, candidate, {**payload.get("data_summary", {}), "prior": {
            k: report[k] for k in ("init", "sources", "samples", "steps", "world_size", "lr")}})
    return report
