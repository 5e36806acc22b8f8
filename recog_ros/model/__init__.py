"""
The model layer: ReCoG's network (``network``), its batched graphs (``graph``), checkpoint files
(``checkpoint``), and the loaded model prepared for fast inference (``inference``).
"""
