"""
Live learning as the node and its worker share it, without ROS and without the training code.

The adaptation folder on disk (``sites``: each site's samples, raster and accepted models;
``priors``; ``disk``: the folder's bound), the messages between the node and its worker and how
the worker is started (``protocol``: by module path, so the node process never imports
``learning``), and the node's side of it (``node_side``: a site entered, resumed
(``resume``), its worker fed, accepted models swapped in, reported (``report``)). The worker's
training loop is ``learning.live``.
"""
