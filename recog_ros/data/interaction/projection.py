"""
The INTERACTION map projection: UTM zone 31 relative to (lat, lon) = (0, 0).

Real INTERACTION maps store lat/lon near the origin; x/y = UTM31(lat, lon) - UTM31(0, 0), which is
what Lanelet2's ``UtmProjector(Origin(0, 0))`` computes. Track CSVs use the same frame.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import Transformer


@lru_cache(maxsize=1)
def _transformers() -> tuple[Transformer, Transformer, float, float]:
    forward = Transformer.from_crs("EPSG:4326", "EPSG:32631", always_xy=True)
    inverse = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)
    east0, north0 = forward.transform(0.0, 0.0)
    return forward, inverse, east0, north0


def latlon_to_xy(lat, lon) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame metres of WGS84 degrees (arrays or scalars)."""
    forward, _, east0, north0 = _transformers()
    east, north = forward.transform(np.asarray(lon, np.float64), np.asarray(lat, np.float64))
    return np.asarray(east) - east0, np.asarray(north) - north0


def xy_to_latlon(x, y) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 degrees (lat, lon) of map-frame metres; inverse of :func:`latlon_to_xy`."""
    _, inverse, east0, north0 = _transformers()
    lon, lat = inverse.transform(np.asarray(x, np.float64) + east0,
                                 np.asarray(y, np.float64) + north0)
    return np.asarray(lat), np.asarray(lon)
