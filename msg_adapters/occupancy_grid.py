"""nav_msgs/OccupancyGrid <-> MapRaster (values 0..1 scaled to 0..100, origin bottom-left)."""
from __future__ import annotations

from nav_msgs.msg import OccupancyGrid
import numpy as np
from recog_ros.common.errors import InputFileError
from recog_ros.data.raster import grid_values, MapRaster, raster_from_grid_values

from .time import ns_to_stamp


def raster_to_occupancy_grid(raster: MapRaster, stamp_ns: int,
                             frame_id: str = "map") -> OccupancyGrid:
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


def occupancy_grid_to_raster(msg: OccupancyGrid) -> MapRaster:
    """Raise InputFileError (a RecogError) for inconsistent sizes or out-of-range values."""
    info = msg.info
    q = info.origin.orientation
    if abs(q.x) + abs(q.y) + abs(q.z) > 1e-6:
        raise InputFileError("OccupancyGrid", "rotated grid origins are not supported",
                             column="info.origin.orientation", value=(q.x, q.y, q.z, q.w))
    data = np.frombuffer(bytes(np.asarray(msg.data, dtype=np.int8).tobytes()), dtype=np.int8)
    return raster_from_grid_values(data, int(info.width), int(info.height), float(info.resolution),
                                   float(info.origin.position.x), float(info.origin.position.y))
