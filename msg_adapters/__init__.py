"""
ROS message <-> recog_ros core types. Plain functions on message objects: no node, no graph.

Each adapter validates what it reads and raises :class:`AdapterError` naming the message field
and value at fault, so the node can log it and carry on with the other objects.
"""
from .occupancy_grid import occupancy_grid_to_raster, raster_to_occupancy_grid
from .odometry import AdapterError, ObjectState, odometry_to_state, state_to_odometry

__all__ = ["AdapterError", "ObjectState", "occupancy_grid_to_raster", "odometry_to_state",
           "raster_to_occupancy_grid", "state_to_odometry"]
