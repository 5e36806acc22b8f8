"""nav_msgs/OccupancyGrid <-> MapRaster (values 0..1 scaled to 0..100, origin bottom-left)."""
from __future__ import annotations

import math

from nav_msgs.msg import OccupancyGrid
import numpy as np
from recog_ros.common.errors import InputFileError
from recog_ros.common.frames import MAP_FRAME
from recog_ros.data.raster import grid_values, MapRaster, raster_from_grid_values

from .time import ns_to_stamp


def raster_to_occupancy_grid(raster: MapRaster, stamp_ns: int,
                             frame_id: str = MAP_FRAME) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(raster.resolution)
    msg.info.height, msg.info.width = (int(n) for n in raster.image.shape)
    msg.info.origin.position.x = float(raster.x_min)
    msg.info.origin.position.y = float(raster.y_min)
    msg.info.origin.orientation.w = 1.0
    msg.data = grid_values(raster).tobytes()
    return msg


def check_occupancy_grid(msg: OccupancyGrid, expected_frame: str = MAP_FRAME,
                         max_cells: int | None = None, max_abs_position_m: float | None = None
                         ) -> None:
    """
    Refuse a grid that cannot be a map of this node, before any of its data is touched.

    Checked: the frame, the cell count against ``max_cells``, a finite resolution and origin
    (within ``max_abs_position_m``), and an unrotated origin. Raises InputFileError naming the
    field and value.
    """
    info = msg.info
    where = "OccupancyGrid"
    if msg.header.frame_id != expected_frame:
        raise InputFileError(where, f"frame must be {expected_frame!r}", column="header.frame_id",
                             value=msg.header.frame_id)
    cells = int(info.width) * int(info.height)
    if max_cells is not None and cells > max_cells:
        raise InputFileError(where, f"{info.width} x {info.height} = {cells} cells, more than "
                             f"max_map_cells ({max_cells})", column="info.width/height")
    origin = info.origin.position
    values = {"info.resolution": info.resolution, "info.origin.position.x": origin.x,
              "info.origin.position.y": origin.y}
    q = info.origin.orientation
    values.update({f"info.origin.orientation.{k}": getattr(q, k) for k in "xyzw"})
    for name, value in values.items():
        if not math.isfinite(value):
            raise InputFileError(where, "not finite", column=name, value=value)
    if max_abs_position_m is not None and max(abs(origin.x), abs(origin.y)) > max_abs_position_m:
        raise InputFileError(where, f"origin beyond +-{max_abs_position_m:g} m",
                             column="info.origin.position", value=(origin.x, origin.y))
    if abs(q.x) + abs(q.y) + abs(q.z) > 1e-6:
        raise InputFileError(where, "rotated grid origins are not supported",
                             column="info.origin.orientation", value=(q.x, q.y, q.z, q.w))


def occupancy_grid_to_raster(msg: OccupancyGrid, expected_frame: str = MAP_FRAME,
                             max_cells: int | None = None,
                             max_abs_position_m: float | None = None) -> MapRaster:
    """Raise InputFileError (a RecogError) for a refused grid, inconsistent sizes or values."""
    check_occupancy_grid(msg, expected_frame, max_cells, max_abs_position_m)
    info = msg.info
    data = np.frombuffer(bytes(np.asarray(msg.data, dtype=np.int8).tobytes()), dtype=np.int8)
    return raster_from_grid_values(data, int(info.width), int(info.height), float(info.resolution),
                                   float(info.origin.position.x), float(info.origin.position.y))
