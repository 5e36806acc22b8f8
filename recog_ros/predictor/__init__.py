"""
The predictor without ROS: what the node does on every message and every tick.

``history`` keeps each object's stamped states, ``core`` runs the tick, ``forward`` the batched
model passes, ``kinematics`` the constant-velocity paths, ``scoring`` the online ADE/FDE,
``parameters`` the one table of node parameters, ``runtime`` the inference threads.
"""
