"""
recog_ros: ReCoG trajectory prediction for ROS 2.

The subpackages are the layers, each importing only those listed before it
(``test/test_layers.py`` enforces it; ``docs/design-notes.md`` gives the reasons):

- ``common``: errors and the frames module (target frame, 0.1 s step, patch size, neighbours);
- ``data``: INTERACTION tracks and Lanelet2 maps, map rasters, rosbag2 bags, SUMO scenes;
- ``model``: the paper's network, its graph builder, checkpoints;
- ``accel``: the accelerator: the prepared model, compiled kernels, engines (model);
- ``learning``: training samples, training, evaluation (data + model + accel);
- ``predictor``: the node's tick without ROS: inputs, history, targets, scoring, parameters;
- ``ros``: the ``predictor`` node and ``recog replay``, the only modules importing rclpy;
- ``tools``: the ``recog`` command line, bench, demo and plots.

``msg_adapters`` (beside this package) turns ROS messages into core types and back; it imports
``common``, ``data`` and ``predictor`` types, and is imported by ``ros`` and ``tools``.
"""
__version__ = "0.1.0"
