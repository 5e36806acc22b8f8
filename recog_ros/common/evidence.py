"""
One rule for comparing two models' errors: every "a does better than b" of the project.

A candidate's acceptance (``learning.acceptance``) and the live worker's reference gate
(``learning.live``), the live model choice (``predictor.choice``), the watch after a swap and
the start's shadow (``predictor.shadow``) and the guard against constant velocity
(``predictor.guard``) all ask one of two questions of two errors measured on the same
predictions, and both are written here, once:

- :func:`beats`: ``a`` is better than ``b`` by the margin ``m``, a fraction of ``b``'s error
  (``a < b (1 - m)``). What a change needs: a candidate to go live, a model in the shadow to be
  published instead.
- :func:`within`: ``a`` is no worse than ``b`` beyond the allowance ``m`` (``a <= b (1 + m)``).
  What keeps a running model running: a swapped-in or learnt model stays while it is within the
  margin of the one it replaced or started from, the model stays published while it is within
  the guard's margin of constant velocity, a candidate passes the reference set while within the
  allowance of the configured model.

Both are false for a non-finite ``a``: a model whose error is not a number never wins and
never keeps its place. The gap between the two (a change must beat by the margin, a keeper is
dropped only beyond it) is the hysteresis that keeps two close models from trading places on
noise. How many paired predictions each comparison waits for is its own setting (the node's
``score_window``, ``model_choice_window``, ``adaptation_watch_predictions``); the rolling
window's default is :data:`WINDOW`.
"""
from __future__ import annotations

import math

WINDOW = 500    # scored predictions in a rolling realized-ADE window (the node's score_window)
MARGIN = 0.02   # how much better a learnt candidate must be (the node's adaptation_margin)


def beats(a: float, b: float, margin: float = 0.0) -> bool:
    """Whether error ``a`` is finite and better than ``b`` by ``margin`` (a fraction of ``b``)."""
    return bool(math.isfinite(a) and a < b * (1.0 - margin))


def within(a: float, b: float, allowance: float = 0.0) -> bool:
    """Whether error ``a`` is finite and at most ``allowance`` (a fraction of ``b``) above it."""
    return bool(math.isfinite(a) and a <= b * (1.0 + allowance))
