"""
The predictor's tick without ROS: observations in, every target's predicted path out.

A tick picks the targets present at the prediction time, brings each one's history and its
neighbours' into the target's frame (``common.frames``, the same code the training samples
use), cuts the map patches, runs the model once per shard of the targets, and turns the paths
back into ``map``. Objects the model does not cover get constant velocity. Everything is keyed
by the object's ``child_frame_id`` and timed by message stamps, never the wall clock; the node
(``ros.node``) only converts messages and calls :class:`Predictor`.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
import time

import numpy as np

from .forward import MIN_TARGETS_PER_SHARD, ShardedForward
from .history import HistoryBuffers, trailing_true
from .kinematics import constant_velocity_paths, fill_back, path_kinematics
from .parameters import Settings
from .scoring import OnlineScore
from ..common.frames import local_to_map, neighbours, PATCH_PX, STEP_NS, target_heading, to_local
from ..data.raster import MapRaster
from ..model.inference import InferenceModel, ReferenceModel
from ..model.network import ReCoG


@dataclass
class TickResult:
    stamp_ns: int
    labels: list[str]
    paths: np.ndarray        # (K, Tf + 1, 2) map frame, point 0 = current position
    yaws: np.ndarray         # (K, Tf + 1)
    velocities: np.ndarray   # (K, Tf + 1, 2) map frame
    fallback: np.ndarray     # (K,) bool: constant velocity instead of the model
    timings_ms: dict[str, float] = field(default_factory=dict)
    tracks_held: int = 0

    @classmethod
    def empty(cls, stamp_ns: int, tf: int, tracks_held: int, timings: dict) -> "TickResult":
        return cls(stamp_ns, [], np.zeros((0, tf + 1, 2)), np.zeros((0, tf + 1)),
                   np.zeros((0, tf + 1, 2)), np.zeros(0, bool), timings, tracks_held)


@dataclass
class _Targets:
    """Rows (into the tick's active slots) predicted by the model and by constant velocity."""

    model: np.ndarray
    constant_velocity: np.ndarray


class _StageTimer:
    """Milliseconds per named stage of one tick, and the total."""

    def __init__(self):
        self.ms: dict[str, float] = {}
        self._start = time.perf_counter()

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[f"{name}_ms"] = (time.perf_counter() - t0) * 1e3

    def finish(self) -> dict[str, float]:
        self.ms["total_ms"] = (time.perf_counter() - self._start) * 1e3
        return self.ms


class Predictor:
    """Per tick: pick targets, build their graphs and crops, one forward pass, back to ``map``."""

    def __init__(self, model: ReCoG, raster: MapRaster | None = None,
                 settings: Settings | None = None,
                 reference: bool = False, threads: int | None = None, **overrides):
        """
        Set up the tick for ``model``.

        ``settings`` (or keyword ``overrides`` of single parameters, see ``predictor.parameters``)
        give the node's parameters. ``threads`` is the number of inference threads as
        ``runtime.configure_inference_threads`` resolved it (default: ``inference_threads``, 0 =
        1). ``reference`` runs the network's own modules instead of the prepared inference paths
        (what ``recog bench --compare-reference`` times).
        """
        self.settings = settings if settings is not None else Settings()
        for name, value in overrides.items():
            setattr(self.settings, name, value)
        s = self.settings
        model = model.to(s.device).eval()
        self.config = model.config
        runner = ReferenceModel(model) if reference else InferenceModel(model)
        self.forward = ShardedForward(runner, s.device, threads or s.inference_threads or 1)
        self.raster = raster
        self.buffers = HistoryBuffers(capacity=self.config.th + self.config.tf + 20,
                                      timeout_s=s.history_timeout_s)
        self.score = OnlineScore(self.config.tf)

    def describe(self) -> str:
        """One line for the log: the model and the inference paths it takes."""
        c = self.config
        return (f"model {c.variant}/{c.rnn}/{c.gnn}/{c.inputs} Th={c.th} Tf={c.tf}; "
                f"{self.forward.runner.describe()}")

    def update(self, name: str, value) -> None:
        """Apply a changed parameter at run time (the node's post-set callback)."""
        setattr(self.settings, name, value)
        if name == "history_timeout_s":
            self.buffers.timeout_ns = int(self.settings.history_timeout_s * 1e9)

    def warm_up(self) -> None:
        """
        Run one throw-away forward pass in every inference thread.

        Lazy allocations and per-thread start-up then do not land on the first tick.
        """
        c = self.config
        targets = MIN_TARGETS_PER_SHARD * self.forward.threads
        patches = None
        if c.variant == "GH":
            patches = np.zeros((targets, PATCH_PX, PATCH_PX), np.float32)
        self.forward(np.zeros((targets, c.th, 5), np.float32),
                     np.zeros((targets, c.th, 5), np.float32), np.ones(targets, np.int64), patches)

    def close(self) -> None:
        """Stop the inference threads (the node calls this when it is destroyed)."""
        self.forward.close()

    def observe(self, label: str, agent: str, stamp_ns: int, x, y, vx, vy, yaw) -> str:
        outcome = self.buffers.add(label, agent, stamp_ns, (x, y, vx, vy, yaw))
        if outcome == "reset":  # predictions made before the jump can never be scored
            self.score.clear_pending()
        return outcome

    def complete_stamp(self) -> int | None:
        """
        Return the newest stamp whose update looks complete.

        Objects arrive one message each; a tick can fall between the first and the last message
        of one update. If an object seen one step before the newest stamp has not reported at the
        newest stamp yet, predict at the previous stamp, where every object is known.
        """
        b = self.buffers
        if b.newest_ns is None or not b.slot_of:
            return b.newest_ns
        previous = b.newest_ns - STEP_NS
        return previous if np.any(b.last_stamps(b.active()) == previous) else b.newest_ns

    # ------------------------------------------------------------------ the tick
    def tick(self, now_ns: int | None = None) -> TickResult:
        timer = _StageTimer()
        now_ns = self.complete_stamp() if now_ns is None else now_ns
        tf = self.config.tf
        if now_ns is None:
            return TickResult.empty(0, tf, len(self.buffers), timer.ms)
        self.buffers.prune(now_ns)
        slots = self.buffers.active()
        if slots.size == 0:
            self.score.score(now_ns, self.buffers)
            return TickResult.empty(now_ns, tf, 0, timer.ms)
        with timer.stage("buffers"):
            grid = now_ns - np.arange(self.config.th - 1, -1, -1, dtype=np.int64) * STEP_NS
            history, valid = self.buffers.resample(slots, grid)          # (S, th, 5), (S, th)
        current = history[:, -1]
        heading = target_heading(current[:, 2], current[:, 3], current[:, 4])
        labels = np.array([self.buffers.labels[s] for s in slots])
        targets = self._select_targets(slots, labels, valid)
        local_paths = self._model_paths(history, valid, heading, targets.model, timer)
        with timer.stage("output"):
            result = self._result(now_ns, labels, current, heading, targets, local_paths)
        result.timings_ms = timer.finish()
        return result

    def _select_targets(self, slots: np.ndarray, labels: np.ndarray,
                        valid: np.ndarray) -> _Targets:
        """Model targets: present, of a target type, within ``max_targets``, enough history."""
        s = self.settings
        agents = np.array([self.buffers.agent[slot] for slot in slots])
        candidates = np.flatnonzero(valid[:, -1] & np.isin(agents, s.target_agent_types))
        over = np.zeros(0, np.int64)
        if s.max_targets and candidates.size > s.max_targets:
            # most recently updated first; ties broken by label for determinism
            last_stamp = self.buffers.last_stamps(slots[candidates])
            order = np.lexsort((labels[candidates], -last_stamp))
            over = candidates[order[s.max_targets:]]
            candidates = candidates[order[:s.max_targets]]
        model = candidates[trailing_true(valid)[candidates] >= s.min_history_steps]
        if s.fallback != "constant_velocity":
            return _Targets(model, np.zeros(0, np.int64))
        return _Targets(model,
                        np.concatenate([np.setdiff1d(candidates, model), over]).astype(np.int64))

    def _model_paths(self, history: np.ndarray, valid: np.ndarray, heading: np.ndarray,
                     targets: np.ndarray, timer: _StageTimer) -> np.ndarray:
        """(len(targets), Tf, 2) model paths in each target's frame."""
        if targets.size == 0:
            return np.zeros((0, self.config.tf, 2))
        with timer.stage("graph"):
            present = np.flatnonzero(valid[:, -1])
            current = history[:, -1, :2]
            rows, counts = neighbours(current[present], np.searchsorted(present, targets),
                                      self.settings.neighbour_radius_m)
            owner = np.repeat(np.arange(targets.size), counts)
            flat = present[rows]
            origin, target_heading_ = current[targets], heading[targets]
            target_local = to_local(fill_back(history[targets], valid[targets]), origin,
                                    target_heading_)
            neighbour_local = to_local(history[flat], origin[owner], target_heading_[owner])
            neighbour_local[~valid[flat]] = 0.0
        with timer.stage("map"):
            patches = None
            if self.config.variant == "GH":
                patches = (self.raster.crops(origin[:, 0], origin[:, 1], target_heading_)
                           if self.raster is not None
                           else np.zeros((targets.size, PATCH_PX, PATCH_PX), np.float32))
        with timer.stage("forward"):
            return self.forward(target_local.astype(np.float32),
                                neighbour_local.astype(np.float32), counts,
                                patches).astype(np.float64)

    def _result(self, now_ns: int, labels: np.ndarray, current: np.ndarray, heading: np.ndarray,
                targets: _Targets, local_paths: np.ndarray) -> TickResult:
        """Paths in ``map`` (model first, then constant velocity), kinematics, and scoring."""
        chosen = np.concatenate([targets.model, targets.constant_velocity]).astype(np.int64)
        origin = current[chosen, :2]
        cv = constant_velocity_paths(origin, current[chosen, 2:4], self.config.tf)
        model = local_to_map(local_paths, current[targets.model, :2], heading[targets.model])
        future = np.concatenate([model, cv[targets.model.size:]])
        paths = np.concatenate([origin[:, None, :], future], axis=1)
        yaws, velocities = path_kinematics(paths, current[chosen, 4], current[chosen, 2:4])
        fallback = np.arange(chosen.size) >= targets.model.size
        result = TickResult(now_ns, labels[chosen].tolist(), paths, yaws, velocities, fallback,
                            tracks_held=len(self.buffers))
        self.score.add(now_ns, result.labels[:targets.model.size], model, cv[:targets.model.size])
        self.score.score(now_ns, self.buffers)
        return result
