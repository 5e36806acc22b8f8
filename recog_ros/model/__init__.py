"""
The model layer: ReCoG's network as the paper writes it, readable on its own.

``network`` is the paper's model, ``graph`` builds its batched graphs, ``checkpoint`` reads and
writes checkpoint files. What makes a loaded model fast (prepared weight layouts, compiled
kernels, other inference engines) is the accelerator layer, ``recog_ros.accel``.
"""
