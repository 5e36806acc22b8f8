"""What the node loads and says at start-up, beside the predictor's own start (``factory``)."""
from __future__ import annotations

from ..data.raster import MapRaster


def map_file_raster(map_file: str) -> MapRaster | None:
    """Rasterize the ``map_file`` parameter's Lanelet2 map, if one is given (else /map has it)."""
    if not map_file:
        return None
    from ..data.interaction import read_lanelet_map
    raster = MapRaster.from_lanelet_map(read_lanelet_map(map_file))
    raster.lit_pixels()
    return raster


def log_startup(log, startup, checkpoint: str | None, raster, status) -> None:
    """Log what the node started with: the model, the map, and what waits for a map."""
    log.info(f"{startup.info[0]}; from {checkpoint or 'the packaged checkpoint'}; "
             f"map: {'map_file' if raster else 'waiting for /map'}")
    for line in startup.info[1:]:
        log.info(line)
    for line in startup.warnings:
        log.warning(line)
    if raster is None and status.no_map_model:
        log.info(f"no map yet: predicting with the {status.active_variant} model (no map "
                 "node) until a map arrives")
