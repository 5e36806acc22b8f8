"""recog_ros: ReCoG trajectory prediction for ROS 2.

Layout: ``interaction`` (INTERACTION-format data: tracks, Lanelet2 maps, projection),
``raster`` (top-view map rasters and local crops), ``bag`` (rosbag2 MCAP writing and reading),
``synth`` (SUMO scene generation), ``samples`` / ``model`` / ``train`` / ``evaluate``
(the learning side), ``predictor_core`` (the node's ROS-free tick logic), ``node`` and
``replay`` (the ROS layer). Only ``node`` and ``replay`` import rclpy.
"""
__version__ = "0.1.0"
