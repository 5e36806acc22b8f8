"""
recog_ros: ReCoG trajectory prediction for ROS 2.

The subpackages are the layers (which may import which: ``test/test_layers.py``; why each sits
where it does: ``docs/design-notes.md``):

- ``common``: errors, frames, metrics, the node-to-worker protocol: what every layer shares;
- ``data``: INTERACTION tracks and Lanelet2 maps, map rasters, rosbag2 bags, SUMO scenes;
- ``model``: the paper's network, its mode head, losses, graph builder, checkpoints;
- ``accel``: the accelerator: the prepared model, compiled kernels, engines, prediction;
- ``learning``: training samples, training, evaluation, site adaptation;
- ``predictor``: the node's tick without ROS: inputs, history, targets, scoring, parameters;
- ``ros``: the ``predictor`` node and ``recog replay``, the only modules importing rclpy;
- ``tools``: the ``recog`` command line, bench, demo and plots.

``msg_adapters`` (beside this package) turns ROS messages into core types and back.
"""
__version__ = "0.1.0"
