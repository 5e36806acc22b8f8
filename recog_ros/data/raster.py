"""
Top-view map rasters: one global raster per map and batched target-centred local crops.

Values follow the authors' renderer: background 0; road_border,
curbstone, guard_rail 1.0; line_thin / pedestrian_marking 0.5 (1 px); line_thick 0.5 (2 px);
stop_line 0.5 (3 px); virtual lines are not drawn.

Pixel convention: the global raster's row 0 is the map's largest y (north up). A local crop is
centred on the target with its heading along +column; row 0 is the target's far left.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import lit_crops
from .interaction.lanelet_map import LaneletMap
from ..common.errors import InputFileError
from ..common.frames import PATCH_PX, RESOLUTION_M
from ..common.lit_patches import LitPatches

# way type -> (value, thickness in px); drawn in this order, so borders win where lines cross.
LINE_STYLE = {
    "line_thin": (0.5, 1), "pedestrian_marking": (0.5, 1), "line_thick": (0.5, 2),
    "stop_line": (0.5, 3), "road_border": (1.0, 1), "curbstone": (1.0, 1), "guard_rail": (1.0, 1),
}
_SHIFT = 4  # cv2 fractional bits: sub-pixel accurate line placement


@dataclass
class MapRaster:
    """A whole map as a float32 image with its placement in the map frame."""

    image: np.ndarray    # (H, W) float32 in [0, 1]
    x_min: float         # map x of the left edge of column 0
    y_max: float         # map y of the top edge of row 0
    resolution: float = RESOLUTION_M
    # the image's lit pixels by row, listed on the first lit crop (``draw`` clears it)
    _lit: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def y_min(self) -> float:
        return self.y_max - self.image.shape[0] * self.resolution

    @classmethod
    def from_lanelet_map(cls, lanelet_map: LaneletMap, resolution: float = RESOLUTION_M,
                         margin_m: float = 30.0) -> "MapRaster":
        x0, y0, x1, y1 = lanelet_map.bounds()
        x_min, y_max = np.floor(x0 - margin_m), np.ceil(y1 + margin_m)
        width = int(np.ceil((x1 + margin_m - x_min) / resolution))
        height = int(np.ceil((y_max - (y0 - margin_m)) / resolution))
        raster = cls(np.zeros((height, width), np.float32), float(x_min), float(y_max), resolution)
        raster.draw(lanelet_map)
        return raster

    def to_pixels(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(column, row) of map coordinates, pixel centres at integers."""
        return ((np.asarray(x) - self.x_min) / self.resolution - 0.5,
                (self.y_max - np.asarray(y)) / self.resolution - 0.5)

    def draw(self, lanelet_map: LaneletMap) -> None:
        """
        Draw each way as `thickness` parallel 1-px polylines, one pixel apart across the way.

        cv2's own thick lines only come in odd widths.
        """
        for way_type, (value, thickness) in LINE_STYLE.items():
            for way in lanelet_map.ways:
                if way.type != way_type:
                    continue
                col, row = self.to_pixels(way.points[:, 0], way.points[:, 1])
                pixels = np.stack([col, row], 1)
                for start, end in zip(pixels[:-1], pixels[1:]):
                    direction = end - start
                    norm = np.hypot(*direction)
                    if norm == 0:
                        continue
                    normal = np.array([-direction[1], direction[0]]) / norm
                    for k in range(thickness):
                        offset = normal * (k - (thickness - 1) / 2)
                        segment = np.round((np.stack([start, end]) + offset) * (1 << _SHIFT))
                        cv2.polylines(self.image, [segment.astype(np.int32)], False, float(value),
                                      1, lineType=cv2.LINE_8, shift=_SHIFT)
        self._lit = None

    def warp_matrices(self, x, y, heading, size: int = PATCH_PX,
                      resolution: float = RESOLUTION_M) -> np.ndarray:
        """(N, 2, 3): the affine map from a target's patch pixel (j, i) to raster pixel."""
        x = np.atleast_1d(np.asarray(x, np.float64))
        y = np.atleast_1d(np.asarray(y, np.float64))
        heading = np.atleast_1d(np.asarray(heading, np.float64))
        cos, sin = np.cos(heading), np.sin(heading)
        scale = resolution / self.resolution
        # patch pixel (j, i) centre in the target frame: u = (j + 0.5 - size/2) * res forward,
        # v = (size/2 - i - 0.5) * res left; raster column/row of that point, affine in (j, i)
        col0 = (x - self.x_min) / self.resolution - 0.5
        row0 = (self.y_max - y) / self.resolution - 0.5
        c = (0.5 - size / 2)
        matrices = np.empty((len(x), 2, 3))
        matrices[:, 0, 0] = cos * scale
        matrices[:, 0, 1] = sin * scale
        matrices[:, 0, 2] = col0 + (cos * c + sin * c) * scale
        matrices[:, 1, 0] = -sin * scale
        matrices[:, 1, 1] = cos * scale
        matrices[:, 1, 2] = row0 + (-sin * c + cos * c) * scale
        return matrices

    def crops(self, x, y, heading, size: int = PATCH_PX, resolution: float = RESOLUTION_M
              ) -> np.ndarray:
        """
        Local patches of N targets: (N, size, size) float32, nearest-pixel sampling.

        Each patch is one cv2.warpAffine with the affine map from patch pixel to raster pixel;
        outside the raster the patch is 0 (background).
        """
        return self.warp(self.warp_matrices(x, y, heading, size, resolution), size)

    def warp(self, matrices: np.ndarray, size: int = PATCH_PX) -> np.ndarray:
        """``crops`` of the patches of ``warp_matrices``."""
        out = np.empty((len(matrices), size, size), np.float32)
        flags = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        for k in range(len(matrices)):
            cv2.warpAffine(self.image, matrices[k], (size, size), dst=out[k], flags=flags,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return out

    def lit_crops(self, matrices: np.ndarray, size: int = PATCH_PX) -> LitPatches | None:
        """
        Crop the patches of ``warp_matrices`` as lit-pixel lists (``data.lit_crops``).

        Equal to ``crops``; None when more than ``lit_crops.MAX_LIT_FRACTION`` of the pixels
        are lit (take ``crops`` then).
        """
        return lit_crops.lit_crops(self.lit_pixels(), self.image.shape, matrices, size)

    def lit_pixels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """List the image's lit pixels by row once (``lit_crops.list_lit_pixels``); kept after."""
        if self._lit is None:
            self._lit = lit_crops.list_lit_pixels(self.image)
        return self._lit


def grid_values(raster: MapRaster) -> np.ndarray:
    """Return the OccupancyGrid data of a raster: 0..100, row-major from the bottom-left."""
    return np.rint(raster.image[::-1] * 100.0).astype(np.int8).ravel()


def raster_from_grid_values(data, width: int, height: int, resolution: float, origin_x: float,
                            origin_y: float, where: str = "OccupancyGrid") -> MapRaster:
    """Inverse of :func:`grid_values`; checks the sizes agree and values lie in 0..100."""
    data = np.asarray(data)
    if width <= 0 or height <= 0 or data.size != width * height:
        raise InputFileError(where, f"inconsistent grid: width {width} x height {height} = "
                             f"{width * height} cells, data has {data.size}")
    if not (np.isfinite(resolution) and resolution > 0):
        raise InputFileError(where, "grid resolution must be positive", column="info.resolution",
                             value=resolution)
    values = data.astype(np.int16).reshape(height, width)
    values = np.where(values < 0, 0, values)  # -1 (unknown) reads as background
    if values.max(initial=0) > 100:
        raise InputFileError(where, "grid values must lie in -1..100", column="data",
                             value=int(values.max()))
    image = (values[::-1] / 100.0).astype(np.float32)
    return MapRaster(image, float(origin_x), float(origin_y) + height * resolution,
                     float(resolution))
