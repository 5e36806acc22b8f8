"""The data layer: INTERACTION tracks, Lanelet2 maps and the map projection."""
from .lanelet_map import LaneletMap, MapWay, read_lanelet_map, write_lanelet_map
from .layout import InteractionRoot, Recording
from .tracks import AGENT_TYPES, read_track_csv, track_label, Tracks, write_track_csv

__all__ = ["AGENT_TYPES", "InteractionRoot", "LaneletMap", "MapWay", "Recording", "Tracks",
           "read_lanelet_map", "read_track_csv", "track_label", "write_lanelet_map",
           "write_track_csv"]
