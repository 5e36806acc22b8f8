"""The ROS layer: the ``predictor`` node and the bag player; the only modules that import rclpy."""
