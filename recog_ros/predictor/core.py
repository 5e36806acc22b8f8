"""
The predictor's work without ROS: observations in, every object's predicted path out, per update.

``observe`` judges each observation on its own (physical bounds; its stamp against the object's
own history and against the node clock) and files it into the history and into the current
tracker cycle (``updates``). ``tick`` takes the newest complete update and predicts every object
in it: model targets through the model (their histories and neighbours in the target's frame,
``common.frames``, the code the training samples use; map patches; one batched forward pass per
shard), everything else by constant velocity, each flagged with its reason. Global state is
reset only by the clock jumping back, or by a whole cycle of stamps jumping back together.

Everything is keyed by the object's ``child_frame_id`` and timed by message stamps; the node
(``ros.node``) only converts messages, keeps time and calls :class:`Predictor`.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
import time

import numpy as np
import torch

from .forward import PendingCrops, ShardedForward
from .guard import ModelGuard
from .history import HistoryBuffers, trailing_true
from .judgement import InputJudge
from .kinematics import constant_velocity_paths, path_kinematics
from .parameters import check_against_model, check_settings_against_model, Settings
from .scoring import OnlineScore
from .updates import Update, UpdateTracker
from .vehicle_rows import PendingHistories
from ..accel.engines import runner_with_fallback
from ..common.errors import RecogError
from ..common.frames import local_to_map, neighbours, PATCH_PX, STEP_NS, target_heading
from ..data.raster import MapRaster
from ..model.network import ReCoG

# why a target is not predicted by the model; index = TickResult.reason
REASONS = ("model", "short_history", "other_type", "over_max_targets", "non_finite", "guard")
MODEL, SHORT_HISTORY, OTHER_TYPE, OVER_MAX_TARGETS, NON_FINITE, GUARD = range(len(REASONS))


@dataclass
class TickResult:
    stamp_ns: int
    labels: list[str]
    paths: np.ndarray        # (K, Tf + 1, 2) map frame, point 0 = current position
    yaws: np.ndarray         # (K, Tf + 1)
    velocities: np.ndarray   # (K, Tf + 1, 2) map frame
    reason: np.ndarray       # (K,) int: index into REASONS, MODEL for the model's own paths
    timings_ms: dict[str, float] = field(default_factory=dict)
    tracks_held: int = 0
    # every object's futures, most likely first: (K, M, Tf + 1, 2) map frame, mode 0 = paths;
    # (K, M) probabilities, 0 past an object's mode count; (K,) modes of each object (the
    # model's M, or 1 for constant velocity). None: one mode each, ``paths`` with probability 1
    modes: np.ndarray | None = None
    mode_probabilities: np.ndarray | None = None
    mode_counts: np.ndarray | None = None

    def all_modes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(modes, probabilities, counts) as the fields say, also where they are None."""
        if self.modes is not None:
            return self.modes, self.mode_probabilities, self.mode_counts
        count = len(self.labels)
        return (self.paths[:, None], np.ones((count, 1)), np.ones(count, np.int64))

    @property
    def fallback(self) -> np.ndarray:
        """(K,) bool: constant velocity instead of the model."""
        return self.reason != MODEL

    @classmethod
    def empty(cls, stamp_ns: int, tf: int, tracks_held: int = 0) -> "TickResult":
        return cls(stamp_ns, [], np.zeros((0, tf + 1, 2)), np.zeros((0, tf + 1)),
                   np.zeros((0, tf + 1, 2)), np.zeros(0, np.int64), {}, tracks_held)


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
    """Observations in; per complete update, every object's path out (see the module)."""

    def __init__(self, model: ReCoG, raster: MapRaster | None = None,
                 settings: Settings | None = None,
                 threads: int | None = None, no_map_model: ReCoG | None = None,
                 engine: str | None = None, **overrides):
        """
        Set up the tick for ``model``.

        ``settings`` (or keyword ``overrides`` of single parameters, see ``predictor.parameters``)
        give the node's parameters. ``threads`` is the number of inference threads as
        ``runtime.configure_inference_threads`` resolved it (default: ``inference_threads``, 0 =
        1). ``engine`` (default: the ``engine`` parameter) may be any of ``accel.engines.ENGINES``,
        also those the node does not offer (the bench times them; ``reference`` is the network's
        own modules, what ``recog bench --compare-reference`` times). ``no_map_model`` (a GR or R
        model of the same Th and Tf) predicts while ``raster`` is None, instead of the map model on
        an empty map, which it was never trained on.
        """
        self.settings = settings if settings is not None else Settings()
        for name, value in overrides.items():
            setattr(self.settings, name, value)
        s = self.settings
        model = model.to(s.device).eval()
        self.config = model.config
        check_settings_against_model(s, self.config)
        shards = threads or s.inference_threads or 1
        engine = engine or s.engine
        # each shard's engine call gets the cores the shards leave it (torch's intra-op count)
        engine_threads = torch.get_num_threads()
        runner, self.engine_note = runner_with_fallback(model, engine, engine_threads)
        self.forward = ShardedForward(runner, s.device, shards)
        self.no_map_runner = None
        if no_map_model is not None and model.config.variant == "GH":
            other = no_map_model.config
            if other.variant == "GH" or (other.th, other.tf) != (self.config.th, self.config.tf):
                raise RecogError(f"the no-map model must be GR or R with Th={self.config.th} and "
                                 f"Tf={self.config.tf}, got {other.variant} Th={other.th} "
                                 f"Tf={other.tf}")
            no_map_model = no_map_model.to(s.device).eval()
            self.no_map_runner, _ = runner_with_fallback(no_map_model, engine, engine_threads)
        self.raster = raster
        self.buffers = HistoryBuffers(capacity=self.config.th + self.config.tf + 20,
                                      timeout_s=s.history_timeout_s)
        self.updates = UpdateTracker(STEP_NS)
        self.score = OnlineScore(self.config.tf, s.score_window)
        self.guard = ModelGuard(s.model_guard, s.guard_margin)
        self.guard_change: str | None = None  # the last scoring's guard decision change, if any
        self._unscored_ns: int | None = None  # the last tick's update time, until scored
        self.inputs = InputJudge(self.settings, self.buffers, self.updates,
                                 on_reset=self.score.clear_pending)
        self._engine, self._engine_threads = engine, engine_threads
        # accepted observations (label, agent, stamp, x, y, vx, vy, yaw) for live adaptation;
        # None while nobody takes them
        self.recorded: list | None = None

    def describe(self) -> str:
        """One line for the log: the model and the inference paths it takes."""
        c = self.config
        no_map = ""
        if self.no_map_runner is not None:
            other = self.no_map_runner.config
            no_map = f"; without a map: {other.variant}" + (
                f" K={other.modes}" if other.modes > 1 else "")
        modes = f" K={c.modes} modes ({c.mode_decoder} decoder)" if c.modes > 1 else ""
        return (f"model {c.variant}/{c.rnn}/{c.gnn}/{c.inputs} Th={c.th} Tf={c.tf}{modes}"
                f"{no_map}; {self.forward.runner.describe()}")

    @property
    def neighbour_radius_m(self) -> float:
        """Return the radius of the tick's graphs: the parameter, or the checkpoint's when 0."""
        return self.settings.neighbour_radius_m or self.config.neighbour_radius_m

    @property
    def active_variant(self) -> str:
        """Name the variant predicting now: the no-map model's while a map model has no map."""
        return self._runner().config.variant

    def _runner(self):
        if self.raster is None and self.no_map_runner is not None:
            return self.no_map_runner
        return self.forward.runner

    def update(self, name: str, value) -> None:
        """Apply a changed parameter at run time (the node's post-set callback)."""
        check_against_model(name, value, self.config)
        setattr(self.settings, name, value)
        if name == "history_timeout_s":
            self.buffers.timeout_ns = int(self.settings.history_timeout_s * 1e9)
        elif name == "model_guard":
            self.guard.enabled = value
        elif name == "guard_margin":
            self.guard.margin = value
        elif name == "score_window":
            self.score.resize(value)

    def close(self) -> None:
        """Stop the inference threads (the node calls this when it is destroyed)."""
        self.forward.close()

    # ------------------------------------------------------------------ input
    def observe(self, label: str, agent: str, stamp_ns: int, x, y, vx, vy, yaw,
                clock_ns: int | None = None, received_s: float | None = None) -> str:
        """Judge and store one observation (``judgement.InputJudge.observe``)."""
        verdict = self.inputs.observe(label, agent, stamp_ns, x, y, vx, vy, yaw, clock_ns,
                                      received_s)
        recorded = self.recorded
        if recorded is not None and verdict == "ok":
            recorded.append((label, agent, stamp_ns, x, y, vx, vy, yaw))
        return verdict

    def prepare_runner(self, model: ReCoG):
        """
        Make the runner of a replacement for the main model, on the caller's thread.

        It must be the main model's variant with its Th and Tf; it runs on the same engine.
        """
        c, n = self.config, model.config
        if (n.variant, n.th, n.tf) != (c.variant, c.th, c.tf):
            raise RecogError(f"a replacement model must be {c.variant} with Th={c.th} and "
                             f"Tf={c.tf}, got {n.variant} Th={n.th} Tf={n.tf}")
        runner, _ = runner_with_fallback(model.to(self.settings.device).eval(), self._engine,
                                         self._engine_threads)
        return runner

    def swap_runner(self, runner) -> None:
        """
        Put a prepared runner in the main model's place: one assignment, between two ticks.

        A tick takes the runner once (``_runner``), so it runs on the old model or the new one,
        never on a mixture; the online scores and the guard go on, now judging the new model.
        """
        self.forward.runner = runner

    def check_clock(self, clock_ns: int | None) -> bool:
        """Reset everything when the node clock jumps back (a bag looped); True if it did."""
        return self.inputs.check_clock(clock_ns)

    def reset(self) -> None:
        """Forget every object, the open update and the unscored predictions."""
        self.inputs.reset()

    @property
    def rejections(self):
        """Count dropped observations by rule and object (``rejections.Rejections``)."""
        return self.inputs.rejections

    @property
    def unknown_types(self) -> set[str]:
        """Name the agent types seen that the node does not know (constant velocity for them)."""
        return self.inputs.unknown_types

    @property
    def resets(self) -> int:
        """Count how often every object's history was cleared (a bag looped, a source restart)."""
        return self.inputs.resets

    # ------------------------------------------------------------------ the tick
    def tick(self, clock_ns: int | None = None, now_s: float | None = None,
             last_input_s: float | None = None) -> TickResult | None:
        """
        Predict the oldest complete update not predicted yet, or return None when there is none.

        Call it until it returns None: more than one update can be complete at once.

        ``clock_ns`` is the node clock (None: judge by stamps alone), ``now_s`` steady time,
        ``last_input_s`` the steady time the newest input arrived (see ``updates``). Objects not
        seen for ``history_timeout_s`` are forgotten first (see the code for what counts).
        """
        self.score_pending()
        timer = _StageTimer()
        if now_s is None and last_input_s is None and self.inputs.active_since_s is not None:
            # a caller on steady time that does not say when input last came: input counts as
            # quiet from its newest arrival or from the end of the previous tick, whichever is
            # later, so that a slow tick (the first forward pass compiling its kernels) does not
            # make every object look unheard of (the node passes last_input_s the same way)
            last_input_s = self.inputs.active_since_s
        now_s = time.monotonic() if now_s is None else now_s
        # forgotten: objects whose newest stamp is older than the newest stamp of any object by
        # history_timeout_s, and, once no input at all has arrived for that long, every object
        # not heard of for that long; not by the clock, which runs on while a busy node still
        # works through queued input
        if self.inputs.newest_ns is not None:
            timeout_s = self.buffers.timeout_ns / 1e9
            quiet = last_input_s is None or now_s - last_input_s > timeout_s
            self.buffers.prune(self.inputs.newest_ns, now_s if quiet else None)
        update = self.updates.take(now_s, set(self.buffers.slot_of), last_input_s)
        if update is None:
            return None
        slots = np.array([self.buffers.slot_of[label] for label in update.labels
                          if label in self.buffers.slot_of], np.int64)
        tf = self.config.tf
        if slots.size == 0:
            return TickResult.empty(update.newest_ns, tf, len(self.buffers))
        with timer.stage("buffers"):
            history, valid = self._histories(slots, update)
        current = history[:, -1]
        heading = target_heading(current[:, 2], current[:, 3], current[:, 4])
        labels = np.array([self.buffers.labels[s] for s in slots])
        targets, reasons = self._select_targets(slots, labels, valid)
        local_paths = self._model_paths(history, valid, heading, targets, timer)
        with timer.stage("output"):
            result = self._result(update.newest_ns, labels, current, heading, targets, reasons,
                                  local_paths)
        result.timings_ms = timer.finish()
        if self.inputs.active_since_s is not None:
            self.inputs.active_since_s = max(self.inputs.active_since_s, time.monotonic())
        return result

    def _histories(self, slots: np.ndarray, update: Update) -> tuple[np.ndarray, np.ndarray]:
        """(S, Th, 5) states on the 0.1 s grid ending at the update's time, and the mask."""
        grid = update.newest_ns - np.arange(self.config.th - 1, -1, -1, dtype=np.int64) * STEP_NS
        return self.buffers.resample(slots, grid, extrapolate_ns=self.updates.period_ns)

    def _select_targets(self, slots: np.ndarray, labels: np.ndarray, valid: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """
        Rows for the model, and every row's reason (MODEL or why constant velocity).

        Model targets: covered now, of a target type, with enough history, within
        ``max_targets`` (most recently updated first). With ``fallback`` none, the others get
        no prediction: their reason is -1.
        """
        s = self.settings
        agents = np.array([self.buffers.agent[slot] for slot in slots])
        reason = np.full(len(slots), MODEL, np.int64)
        reason[~np.isin(agents, s.target_agent_types)] = OTHER_TYPE
        reason[(reason == MODEL) & (trailing_true(valid) < s.min_history_steps)] = SHORT_HISTORY
        reason[~valid[:, -1]] = -1  # not covered at the update's time: nothing to predict from
        candidates = np.flatnonzero(reason == MODEL)
        if s.max_targets and candidates.size > s.max_targets:
            # most recently updated first; ties broken by label for determinism
            last_stamp = self.buffers.last_stamps(slots[candidates])
            order = np.lexsort((labels[candidates], -last_stamp))
            reason[candidates[order[s.max_targets:]]] = OVER_MAX_TARGETS
        if s.fallback != "constant_velocity":
            reason[reason != MODEL] = -1
        return np.flatnonzero(reason == MODEL), reason

    def _model_paths(self, history: np.ndarray, valid: np.ndarray, heading: np.ndarray,
                     targets: np.ndarray, timer: _StageTimer) -> tuple[np.ndarray, np.ndarray]:
        """(len(targets), K, Tf, 2) model modes in each target's frame, and (len(targets), K)."""
        if targets.size == 0:
            k = self._runner().config.modes
            return np.zeros((0, k, self.config.tf, 2)), np.zeros((0, k))
        with timer.stage("graph"):  # the vehicle rows themselves are made in the shards
            present = np.flatnonzero(valid[:, -1])
            current = history[:, -1, :2]
            rows, counts = neighbours(current[present], np.searchsorted(present, targets),
                                      self.neighbour_radius_m)
            origin, target_heading_ = current[targets], heading[targets]
            histories = PendingHistories(history, valid, targets, present[rows], counts, origin,
                                         target_heading_)
        runner = self._runner()
        with timer.stage("map"):  # the crops themselves are made in the shards (forward)
            patches = None
            if runner.config.variant == "GH":
                patches = (PendingCrops(self.raster, self.raster.warp_matrices(
                               origin[:, 0], origin[:, 1], target_heading_), runner)
                           if self.raster is not None
                           else np.zeros((targets.size, PATCH_PX, PATCH_PX), np.float32))
        with timer.stage("forward"):
            paths, probabilities = self.forward(histories, patches, runner)
        timer.ms.update({f"forward_{name}": ms for name, ms in self.forward.last_stages.items()})
        return paths.astype(np.float64), probabilities.astype(np.float64)

    def _result(self, stamp_ns: int, labels: np.ndarray, current: np.ndarray, heading: np.ndarray,
                targets: np.ndarray, reason: np.ndarray,
                local_modes: tuple[np.ndarray, np.ndarray]) -> TickResult:
        """
        Paths in ``map`` (model first, then constant velocity), kinematics, modes, and scoring.

        The path of a model target is its most likely mode; guard and scoring judge that one.
        """
        local, probabilities = local_modes
        count, k, tf = local.shape[:3]
        model_modes = local_to_map(local.reshape(count, k * tf, 2), current[targets, :2],
                                   heading[targets]).reshape(count, k, tf, 2)
        finite = (np.isfinite(model_modes).all(axis=(1, 2, 3))
                  & np.isfinite(probabilities).all(axis=1))
        if not finite.all():  # the model's output is never published unless finite
            reason[targets[~finite]] = NON_FINITE
            targets, model_modes = targets[finite], model_modes[finite]
            probabilities = probabilities[finite]
        model = model_modes[:, 0]
        others = np.flatnonzero(reason > MODEL)
        chosen = np.concatenate([targets, others])
        origin = current[chosen, :2]
        cv = constant_velocity_paths(origin, current[chosen, 2:4], self.config.tf)
        guarded = self.guard.engaged  # the model runs in the shadow; constant velocity goes out
        future = cv if guarded else np.concatenate([model, cv[targets.size:]])
        paths = np.concatenate([origin[:, None, :], future], axis=1)
        yaws, velocities = path_kinematics(paths, current[chosen, 4], current[chosen, 2:4])
        published_reason = reason[chosen]
        if guarded:
            published_reason[:targets.size] = GUARD
        result = TickResult(stamp_ns, labels[chosen].tolist(), paths, yaws, velocities,
                            published_reason, tracks_held=len(self.buffers))
        if k > 1:
            self._attach_modes(result, origin[:targets.size], model_modes, probabilities,
                               guarded)
        self.score.add(stamp_ns, result.labels[:targets.size], model, cv[:targets.size],
                       model_modes if k > 1 else None)
        self._unscored_ns = stamp_ns
        return result

    @staticmethod
    def _attach_modes(result: TickResult, origin: np.ndarray, model_modes: np.ndarray,
                      probabilities: np.ndarray, guarded: bool) -> None:
        """Give ``result`` every object's modes: the model's, or its one published path."""
        count, k = len(result.labels), model_modes.shape[1]
        modes = np.zeros((count, k) + result.paths.shape[1:])
        modes[:, 0] = result.paths
        weights = np.zeros((count, k))
        weights[:, 0] = 1.0
        counts = np.ones(count, np.int64)
        if not guarded:  # under the guard every object goes out as one constant-velocity mode
            targets = len(origin)
            modes[:targets, :, 0] = origin[:, None]
            modes[:targets, :, 1:] = model_modes
            weights[:targets] = probabilities
            counts[:targets] = k
        result.modes, result.mode_probabilities, result.mode_counts = modes, weights, counts

    def score_pending(self) -> str | None:
        """
        Score the predictions whose future the last tick's update completed; update the guard.

        Bookkeeping for ``/diagnostics`` and for the guard's decision at the next tick, so the
        node calls it once the tick's output is published; ``tick`` calls it first for whatever
        a caller left unscored. The guard decides each tick with the scores of the ticks before
        it, either way. Returns the guard's decision change, if any, also kept in
        ``guard_change`` until the next scoring (so a change found by ``tick``'s own call is
        still there when that tick returns).
        """
        if self._unscored_ns is None:
            return None
        self.score.score(self._unscored_ns, self.buffers)
        self._unscored_ns = None
        self.guard_change = self.guard.update(self.score)
        return self.guard_change
