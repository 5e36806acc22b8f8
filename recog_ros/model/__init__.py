"""
The model layer: ReCoG's network and what serves it.

``network`` is the paper's model, ``graph`` builds its batched graphs, ``checkpoint`` reads and
writes checkpoint files, ``inference`` prepares a loaded model for fast inference.
"""
