"""
Models that predict in the shadow of the published one, on a share of the same targets.

After live adaptation swaps a model in, the model it replaced runs in the shadow (the watch,
:class:`SwapWatch`): once both have been scored on ``watch_samples`` of the same predictions, a
new model whose realized ADE is worse than the old one's by the margin is swapped back out.
Between swaps the model the site started from (the configured one, or the prior) runs in the
shadow in the same way, over a rolling window of as many predictions, so that a learnt model
that drifts slowly below it is seen too: the same rule, against the start.

Each tick a shadow predicts a block of the targets (``share`` of them, the next block each tick,
so every target takes its turn), from the tick's own histories and map; its paths and the
published ones for the same targets are scored alike once their future is in
(``scoring.PairedScore``). The published output never waits for them: they run once it is out
(``Predictor.score_pending``).
"""
from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass, field
import math

import numpy as np

from .forward import target_inputs
from .scoring import PairedScore
from ..common.evidence import MARGIN, WINDOW, within
from ..common.frames import local_to_map


class _NoTimer:
    """A stage timer that times nothing (the shadows' inputs are not the tick's stages)."""

    ms: dict = {}

    def stage(self, name: str):
        return nullcontext()


@dataclass
class Shadow:
    """One runner in the shadow: which model slot it would fill, and its paired score."""

    name: str
    runner: object
    role: str
    score: PairedScore
    offset: int = field(default=0)


class Shadows:
    """The runners predicting in the shadow of the published one (see the module)."""

    def __init__(self, tf: int, share: float = 0.2, window: int = WINDOW):
        self.tf, self.share, self.window = tf, share, window
        self.entries: dict[str, Shadow] = {}
        self.failed: list[str] = []  # what they raised, for the caller to log once
        self.broken: list = []  # the runners that raised: not put in the shadow again

    def add(self, name: str, runner, role: str, window: int | None = None) -> Shadow:
        """Start a shadow; its rolling window is ``window`` paired predictions (default ours)."""
        self.entries[name] = Shadow(name, runner, role,
                                    PairedScore(self.tf, window or self.window))
        return self.entries[name]

    def remove(self, name: str) -> None:
        self.entries.pop(name, None)

    @property
    def failures(self) -> int:
        """Shadow runs that raised (each such shadow removed, its runner not run there again)."""
        return len(self.broken)

    def is_broken(self, runner) -> bool:
        """Whether ``runner`` raised in the shadow before (it is not run there again)."""
        return any(runner is other for other in self.broken)

    def take_failed(self) -> list[str]:
        """Return what failed shadows raised since the last call, once each."""
        failed, self.failed = self.failed, []
        return failed

    def clear_pending(self) -> None:
        """Forget unscored pairs (after a reset their future can never be observed)."""
        for shadow in self.entries.values():
            shadow.score.pending.clear()

    def run(self, sharded, roles: set[str], inputs: dict, published: np.ndarray,
            labels: np.ndarray, stamp_ns: int) -> None:
        """
        Let every shadow of one of ``roles`` predict its block of the published targets.

        ``inputs``: the tick's ``history``, ``valid``, ``heading``, ``targets`` (the rows the
        published model predicted, in the order of ``published``: their (T, Tf, 2) paths in
        ``map``), ``raster`` and ``radius_m``.
        """
        targets = inputs["targets"]
        for shadow in [s for s in self.entries.values() if s.role in roles]:
            if not targets.size:
                continue
            count = max(1, math.ceil(self.share * targets.size))
            block = (shadow.offset + np.arange(count)) % targets.size
            shadow.offset = int((shadow.offset + count) % targets.size)
            rows = targets[block]
            try:
                paths = self._paths(sharded, shadow, inputs, rows)
            except Exception as error:  # a shadow must never cost the published output
                self.remove(shadow.name)
                self.broken.append(shadow.runner)
                self.failed.append(f"the {shadow.name} model in the shadow failed and was "
                                   f"removed: {error!r}")
                continue
            shadow.score.add(stamp_ns, labels[rows].tolist(), paths, published[block])

    @staticmethod
    def _paths(sharded, shadow: Shadow, inputs: dict, rows: np.ndarray) -> np.ndarray:
        """(R, Tf, 2) the shadow's most likely paths for ``rows``, in ``map``."""
        histories, patches = target_inputs(
            shadow.runner, inputs["history"], inputs["valid"], inputs["heading"], rows,
            inputs["raster"], inputs["radius_m"], _NoTimer())
        local, _ = sharded(histories, patches, shadow.runner)
        current = inputs["history"][rows, -1, :2]
        return local_to_map(local[:, 0].astype(np.float64), current, inputs["heading"][rows])

    def score(self, now_ns: int, buffers) -> None:
        for shadow in self.entries.values():
            shadow.score.score(now_ns, buffers)


class SwapWatch:
    """
    A learnt model judged live against a reference model: the one it replaced, or the start.

    One rule for both: once both are scored on ``samples`` of the same predictions, a live model
    whose realized ADE is not within ``margin`` of the reference's (``common.evidence.within``)
    is swapped out for it.
    """

    NAME = "replaced"
    START = "start"  # the shadow of the model the site started from, between swaps

    def __init__(self, models, shadows: Shadows, samples: int = 300, margin: float = MARGIN):
        self.models, self.shadows = models, shadows
        self.samples, self.margin = samples, margin
        self.watching: tuple | None = None  # (role, the replaced runner, the new runner)
        self.rollbacks = 0  # swaps undone, to the replaced model or to the start
        self.start_rollbacks = 0  # of which to the start, between swaps
        self.kept = 0
        self.last: str | None = None

    def check(self, role: str) -> None:
        """Before a tick that publishes ``role``: watch a new swap, else shadow the start."""
        replaced = self.models.take_replaced()
        if replaced is not None:
            self.watching = replaced
            self.shadows.remove(self.START)  # one judge at a time: the swap's
            self.shadows.add(self.NAME, replaced[1], replaced[0])
        if self.watching is not None:
            return
        start, live = self.models.started.get(role), self.models.runner(role)
        shadow = self.shadows.entries.get(self.START)
        if start is None or start is live or self.shadows.is_broken(start):
            if shadow is not None:
                self.shadows.remove(self.START)
        elif shadow is None or shadow.runner is not start or shadow.role != role:
            self.shadows.add(self.START, start, role, self.samples)

    def decide(self) -> str | None:
        """Once both models are scored enough: keep the live one, or swap back (a log line)."""
        if self.watching is not None:
            return self._decide_swap()
        shadow = self.shadows.entries.get(self.START)
        if shadow is None or shadow.score.samples < self.samples:
            return None
        start_ade, _, n = shadow.score.a.summary()  # the rolling window: a drift shows
        live_ade, _, _ = shadow.score.b.summary()
        role = shadow.role
        if within(live_ade, start_ade, self.margin) or self.models.runner(role) is None:
            return None
        self.shadows.remove(self.START)
        self.models.swap(shadow.runner, role, watch=False)
        self.rollbacks += 1
        self.start_rollbacks += 1
        self.last = (f"rolled back the {role} model to the one the site started from: realized "
                     f"ADE {live_ade:.3f} m against {start_ade:.3f} m on the same last {n} "
                     "predictions")
        return self.last

    def _decide_swap(self) -> str | None:
        shadow = self.shadows.entries.get(self.NAME)
        if shadow is None or shadow.score.samples < self.samples:
            return None
        role, previous, new = self.watching
        self.watching = None
        self.shadows.remove(self.NAME)
        old_ade, _, n = shadow.score.a.cumulative()
        new_ade, _, _ = shadow.score.b.cumulative()
        if within(new_ade, old_ade, self.margin) or self.models.runner(role) is not new:
            self.kept += 1
            return None
        self.models.swap(previous, role, watch=False)
        if self.models.started.get(role) is new:  # a prior that proved worse: not the start
            self.models.set_start(previous, role)
        self.rollbacks += 1
        self.last = (f"rolled back the swap of the {role} model: realized ADE {new_ade:.3f} m "
                     f"against the model it replaced {old_ade:.3f} m on the same {n} "
                     "predictions")
        return self.last
