"""
The predictor's tick without ROS: observations in, every object's futures out, per update.

``observe`` judges each observation on its own (``judgement``) and files it into the history and
into the current tracker cycle (``updates``). ``tick`` takes the oldest complete update and
predicts every object in it: model targets through the model (their histories and neighbours in
the target's frame, ``common.frames``, the code the training samples use; map patches; one
batched forward pass per shard, ``forward``), everything else by constant velocity, each
flagged with its reason (``result``). The models it runs are ``models.TickModels``; when input
counts as quiet is ``input_clock.InputClock``'s to say; the node's diagnostics read
:meth:`Predictor.status`.

Everything is keyed by the object's ``child_frame_id`` and timed by message stamps; the node
(``ros.node``) only converts messages, keeps time and calls :class:`Predictor`.
"""
from __future__ import annotations

import numpy as np
import torch

from .choice import ModelChoice
from .forward import ShardedForward, target_inputs
from .guard import ModelGuard
from .history import HistoryBuffers
from .input_clock import InputClock
from .judgement import InputJudge
from .models import TickModels
from .parameters import check_against_model, check_settings_against_model, Settings
from .result import assemble, TickResult
from .scoring import OnlineScore
from .shadow import Shadows, SwapWatch
from .stage_timer import StageTimer
from .status import PredictorStatus, snapshot
from .targets import select_targets
from .updates import Update, UpdateTracker
from ..common.frames import STEP_NS, target_heading
from ..data.raster import MapRaster
from ..live.protocol import Observation
from ..model.network import ReCoG


class Predictor:
    """Observations in; per complete update, every object's futures out (see the module)."""

    def __init__(self, model: ReCoG, raster: MapRaster | None = None,
                 settings: Settings | None = None, threads: int | None = None,
                 no_map_model: ReCoG | None = None, engine: str | None = None,
                 clock: InputClock | None = None, **overrides):
        """
        Set up the tick for ``model`` (and, for a GH model, its ``no_map_model``).

        ``settings`` (or keyword ``overrides`` of single parameters) give the node's parameters.
        ``threads``: the inference threads (``runtime.configure_inference_threads``; default
        ``inference_threads``, 0 = 1). ``engine`` (default: the parameter) may be any of
        ``accel.engines.ENGINES``. ``clock``: the input clock the node shares with its tick loop
        and diagnostics (default: one of its own, on steady time).
        """
        self.settings = s = settings if settings is not None else Settings()
        for name, value in overrides.items():
            setattr(s, name, value)
        self.config = model.config
        check_settings_against_model(s, self.config)
        # each shard's engine call gets the cores the shards leave it (torch's intra-op count)
        self.models = TickModels(model, no_map_model, engine or s.engine, s.device,
                                 torch.get_num_threads())
        self.sharded = ShardedForward(s.device, threads or s.inference_threads or 1)
        self.raster = raster
        self.clock = clock if clock is not None else InputClock()
        self.buffers = HistoryBuffers(capacity=self.config.th + self.config.tf + 20,
                                      timeout_s=s.history_timeout_s)
        self.update_tracker = UpdateTracker(STEP_NS, self.clock)
        self.online_score = OnlineScore(self.config.tf, s.score_window)
        self.guard = ModelGuard(s.model_guard, s.guard_margin)
        self.guard_change: str | None = None  # the last scoring's guard decision change, if any
        self._unscored_ns: int | None = None  # the last tick's update time, until scored
        self._shadow_work: tuple | None = None  # the last tick's shadow inputs, until run
        self.shadows = Shadows(self.config.tf, share=0.2, window=s.score_window)
        self.watch = SwapWatch(self.models, self.shadows, s.adaptation_watch_predictions,
                               s.adaptation_margin)
        self.choice = ModelChoice(self.models, self.shadows, s)
        self.inputs = InputJudge(s, self.buffers, self.update_tracker, self.clock,
                                 on_reset=self._forget_pending)
        self._observations = None  # where accepted observations go for live adaptation

    @property
    def neighbour_radius_m(self) -> float:
        """Return the radius of the tick's graphs: the parameter, or the checkpoint's when 0."""
        return self.settings.neighbour_radius_m or self.config.neighbour_radius_m

    def set_parameter(self, name: str, value) -> None:
        """Apply a changed parameter at run time (the node's post-set callback)."""
        check_against_model(name, value, self.config)
        setattr(self.settings, name, value)
        if name == "history_timeout_s":
            self.buffers.timeout_ns = int(self.settings.history_timeout_s * 1e9)
        elif name in ("model_guard", "guard_margin"):
            self.guard.configure(self.settings.model_guard, self.settings.guard_margin)
        elif name == "score_window":
            self.online_score.resize(value)
        elif name == "model_choice_window":
            self.shadows.remove(self.choice.NAME)  # a fresh window of the new size

    def use_map(self, raster: MapRaster) -> None:
        """Predict from ``raster`` from the next tick on (the map worker's conversion)."""
        self.raster = raster

    def record_observations(self, sink) -> None:
        """Put every accepted observation into ``sink`` (``put``; None: none recorded)."""
        self._observations = sink

    def close(self) -> None:
        """Stop the inference threads (the node calls this when it is destroyed)."""
        self.sharded.close()

    # ------------------------------------------------------------------ input
    def observe(self, label: str, agent: str, stamp_ns: int, x, y, vx, vy, yaw,
                clock_ns: int | None = None, received_s: float | None = None) -> str:
        """Judge and store one observation that arrived at ``received_s`` (default now)."""
        received_s = self.clock.arrived(received_s)
        verdict = self.inputs.observe(label, agent, stamp_ns, x, y, vx, vy, yaw, clock_ns,
                                      received_s)
        if verdict == "ok" and self._observations is not None:
            self._observations.put(Observation(label, agent, stamp_ns, x, y, vx, vy, yaw))
        return verdict

    def reject(self, label: str, reason: str) -> None:
        """Count an input dropped before it reached the core (a message that did not parse)."""
        self.inputs.rejections.add(label, reason)

    def last_observation(self, label: str):
        """(stamp ns, state) of an object's newest observation, or None (``history``)."""
        return self.buffers.last_observation(label)

    def check_clock(self, clock_ns: int | None) -> bool:
        """Reset everything when the node clock jumps back (a bag looped); True if it did."""
        return self.inputs.check_clock(clock_ns)

    @property
    def history_resets(self) -> int:
        """Count how often every object's history was cleared (a bag looped, a source restart)."""
        return self.inputs.resets

    # ------------------------------------------------------------------ the tick
    def tick(self) -> TickResult | None:
        """
        Predict the oldest complete update not predicted yet, or return None when there is none.

        Call it until it returns None: more than one update can be complete at once.
        """
        self.score_pending()
        timer = StageTimer()
        self.inputs.forget_unheard()
        update = self.update_tracker.take(set(self.buffers.slot_of))
        if update is None:
            return None
        slots = np.array([self.buffers.slot_of[label] for label in update.labels
                          if label in self.buffers.slot_of], np.int64)
        if slots.size == 0:
            return TickResult.empty(update.newest_ns, self.config.tf, len(self.buffers))
        self.watch.check(self.models.role(self.raster is not None))
        self.choice.prepare(self.raster is not None)
        runner = self.models.current(self.raster is not None)  # taken once per tick
        with timer.stage("buffers"):
            history, valid = self._histories(slots, update)
        current = history[:, -1]
        heading = target_heading(current[:, 2], current[:, 3], current[:, 4])
        labels = np.array([self.buffers.labels[s] for s in slots])
        agents = np.array([self.buffers.agent[slot] for slot in slots])
        targets, reasons = select_targets(self.settings, agents, labels, valid,
                                          lambda rows: self.buffers.last_stamps(slots[rows]))
        local_modes = self._model_paths(runner, history, valid, heading, targets, timer)
        with timer.stage("output"):
            result, (scored, model_modes, _) = self._result(
                update.newest_ns, labels, current, heading, targets, reasons, local_modes)
        result.timings_ms = timer.finish()
        if self.shadows.entries:  # run once the output is out (``score_pending``)
            roles = {self.models.role(self.raster is not None), ModelChoice.NAME}
            self._shadow_work = (self.sharded, roles, {
                "history": history, "valid": valid, "heading": heading, "targets": scored,
                "raster": self.raster, "radius_m": self.neighbour_radius_m},
                model_modes[:, 0], labels, update.newest_ns)
        self.clock.worked()
        return result

    def _histories(self, slots: np.ndarray, update: Update) -> tuple[np.ndarray, np.ndarray]:
        """(S, Th, 5) states on the 0.1 s grid ending at the update's time, and the mask."""
        grid = update.newest_ns - np.arange(self.config.th - 1, -1, -1, dtype=np.int64) * STEP_NS
        return self.buffers.resample(slots, grid, extrapolate_ns=self.update_tracker.period_ns)

    def _model_paths(self, runner, history: np.ndarray, valid: np.ndarray, heading: np.ndarray,
                     targets: np.ndarray, timer: StageTimer) -> tuple[np.ndarray, np.ndarray]:
        """(T, K, Tf, 2) the targets' modes in each target's frame, and (T, K) probabilities."""
        if targets.size == 0:
            k = runner.config.modes
            return np.zeros((0, k, self.config.tf, 2)), np.zeros((0, k))
        histories, patches = target_inputs(runner, history, valid, heading, targets,
                                           self.raster, self.neighbour_radius_m, timer)
        with timer.stage("forward"):
            paths, probabilities = self.sharded(histories, patches, runner)
        timer.ms.update({f"forward_{name}": ms for name, ms in self.sharded.last_stages.items()})
        return paths.astype(np.float64), probabilities.astype(np.float64)

    def _result(self, stamp_ns: int, labels: np.ndarray, current: np.ndarray, heading: np.ndarray,
                targets: np.ndarray, reason: np.ndarray, local_modes: tuple) -> tuple:
        """Assemble the result (``result.assemble``); keep its model paths for scoring."""
        result, scored = assemble(stamp_ns, labels, current, heading, reason, targets,
                                  local_modes, self.guard.engaged, len(self.buffers))
        # the guard and the scores judge the most likely mode; the best of all modes too
        targets, model_modes, cv = scored
        count = targets.size
        self.online_score.add(stamp_ns, result.labels[:count], model_modes[:, 0], cv[:count],
                              model_modes if model_modes.shape[1] > 1 else None)
        self._unscored_ns = stamp_ns
        return result, scored

    def _forget_pending(self) -> None:
        """Forget every unscored prediction: after a reset its future can never be observed."""
        self.online_score.clear_pending()
        self.shadows.clear_pending()
        self._shadow_work = None

    def score_pending(self) -> str | None:
        """
        Run the last tick's shadows, score what its update completed; update the guard.

        The shadows predict that tick's targets here, so that no output waits on them. The node
        calls it once the tick's output is out; ``tick`` calls it first for what a caller left
        undone. Returns the guard's (or the choice's) decision change, if any (``guard_change``).
        """
        if self._shadow_work is not None:  # the shadows predict the last tick's targets
            work, self._shadow_work = self._shadow_work, None
            self.shadows.run(*work)
        if self._unscored_ns is None:
            return None
        self.online_score.score(self._unscored_ns, self.buffers)
        self.shadows.score(self._unscored_ns, self.buffers)
        self._unscored_ns = None
        self.watch.decide()
        changes = [self.guard.decide(self.online_score), self.choice.decide(),
                   *self.shadows.take_failed()]
        self.guard_change = "; ".join(c for c in changes if c) or None
        return self.guard_change

    def empty_result(self, stamp_ns: int) -> TickResult:
        """Make the one message with zero targets that follows every track timing out."""
        return TickResult.empty(stamp_ns, self.config.tf)

    def status(self) -> PredictorStatus:
        """Take a snapshot for ``/diagnostics`` (``status.snapshot``)."""
        return snapshot(self)
