"""
The data layer: INTERACTION-format scenes, their maps as rasters, and rosbag2 bags of them.

``interaction`` reads and writes the dataset's own files unchanged; ``synth`` makes new scenes
of the same format with SUMO; ``raster`` draws maps; ``bag`` writes and reads MCAP bags.
"""
