"""The predictor's tick logic without ROS: history buffers, per-tick graphs, batched forward passes.

All model targets of a tick go through the model together: one batched forward pass, or on a
multi-core CPU one batched forward pass per shard of the targets, the shards in parallel threads
(``inference_threads``; each target's graph is self-contained, so the shards are independent).

Everything is keyed by the object's ``child_frame_id`` and timed by message stamps (never the
wall clock). The node (``node.py``) only converts messages and calls :class:`Predictor`.
"""
from __future__ import annotations

import math
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from .model import ReCoG, build_graph_batch
from .raster import MapRaster
from .samples import STATE_DIM, target_heading, to_local

MIN_TARGETS_PER_SHARD = 8  # smaller shards cost more in thread hand-over than they save
STEP_NS = 100_000_000
STEP_S = 0.1
JUMP_BACK_NS = 1_000_000_000  # a stamp this far behind the newest one means the source restarted


class HistoryBuffers:
    """Fixed-size ring buffers of stamped states (x, y, vx, vy, yaw), one slot per object.

    All slots live in two preallocated arrays, so resampling every object onto the model's
    0.1 s grid is a handful of array operations, not a loop over objects.
    """

    def __init__(self, capacity: int = 80, timeout_s: float = 1.0, max_objects: int = 4096):
        self.capacity = capacity
        self.timeout_ns = int(timeout_s * 1e9)
        self.max_objects = max_objects
        self.stamps = np.zeros((0, capacity), np.int64)
        self.states = np.zeros((0, capacity, STATE_DIM), np.float64)
        self.count = np.zeros(0, np.int64)   # valid entries per slot
        self.head = np.zeros(0, np.int64)    # next write position per slot
        self.labels: list[str | None] = []
        self.agent: list[str] = []
        self.slot_of: dict[str, int] = {}
        self.free: list[int] = []
        self.newest_ns: int | None = None

    def __len__(self) -> int:
        return len(self.slot_of)

    def clear(self) -> None:
        self.__init__(self.capacity, self.timeout_ns / 1e9, self.max_objects)

    def _slot(self, label: str, agent: str) -> int:
        slot = self.slot_of.get(label)
        if slot is not None:
            return slot
        if len(self.slot_of) >= self.max_objects:
            raise OverflowError(f"history full ({self.max_objects} objects): {label!r} not tracked")
        if self.free:
            slot = self.free.pop()
            self.labels[slot], self.agent[slot] = label, agent
        else:
            slot = len(self.labels)
            grow = max(16, slot)
            if slot >= self.stamps.shape[0]:
                self.stamps = np.concatenate([self.stamps, np.zeros((grow, self.capacity), np.int64)])
                self.states = np.concatenate([self.states, np.zeros((grow, self.capacity, STATE_DIM))])
                self.count = np.concatenate([self.count, np.zeros(grow, np.int64)])
                self.head = np.concatenate([self.head, np.zeros(grow, np.int64)])
            self.labels.append(label)
            self.agent.append(agent)
        self.count[slot] = self.head[slot] = 0
        self.slot_of[label] = slot
        return slot

    def add(self, label: str, agent: str, stamp_ns: int, state) -> str:
        """Store one observation. Returns 'ok', 'duplicate' (same stamp: replaced),
        'out_of_order' (older than the object's newest: dropped) or 'reset' (stamps jumped back:
        every buffer was cleared before storing)."""
        result = "ok"
        if self.newest_ns is not None and stamp_ns < self.newest_ns - JUMP_BACK_NS:
            self.clear()
            result = "reset"
        slot = self._slot(label, agent)
        n = self.count[slot]
        if n:
            last = (self.head[slot] - 1) % self.capacity
            last_stamp = self.stamps[slot, last]
            if stamp_ns == last_stamp:
                self.states[slot, last] = state
                return "duplicate"
            if stamp_ns < last_stamp:
                return "out_of_order"
        position = self.head[slot]
        self.stamps[slot, position] = stamp_ns
        self.states[slot, position] = state
        self.head[slot] = (position + 1) % self.capacity
        self.count[slot] = min(n + 1, self.capacity)
        self.newest_ns = stamp_ns if self.newest_ns is None else max(self.newest_ns, stamp_ns)
        return result

    def last_stamps(self, slots) -> np.ndarray:
        """Stamp of the newest observation of each chosen slot."""
        return self.stamps[slots, (self.head[slots] - 1) % self.capacity]

    def prune(self, now_ns: int) -> list[str]:
        """Forget objects not observed for ``timeout_s`` of message time; returns their labels."""
        slots = self.active()
        stale = slots[now_ns - self.last_stamps(slots) > self.timeout_ns]
        gone = [self.labels[slot] for slot in stale]
        for label, slot in zip(gone, stale.tolist()):
            del self.slot_of[label]
            self.labels[slot] = None
            self.free.append(slot)
        return gone

    def active(self) -> np.ndarray:
        return np.fromiter(self.slot_of.values(), np.int64, len(self.slot_of))

    def ordered(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stamps and states of the chosen slots oldest-first, right-aligned, with a validity mask."""
        k = np.arange(self.capacity)
        index = (self.head[slots, None] + k[None, :]) % self.capacity
        valid = k[None, :] >= self.capacity - self.count[slots, None]
        rows = slots[:, None]
        return self.stamps[rows, index], self.states[rows, index], valid

    def resample(self, slots: np.ndarray, times_ns: np.ndarray, tolerance_ns: int = STEP_NS // 2
                 ) -> tuple[np.ndarray, np.ndarray]:
        """States of each slot at each grid time (linear interpolation between observations,
        nearest observation within tolerance at the ends); mask False where not covered."""
        stamps, states, valid = self.ordered(slots)
        big = np.iinfo(np.int64).max // 4
        stamps = np.where(valid, stamps, -big)
        after = _last_at_or_before(stamps, times_ns)                             # (S, T)
        first_valid = self.capacity - self.count[slots]
        lo = np.clip(after, 0, self.capacity - 1)
        hi = np.clip(after + 1, 0, self.capacity - 1)
        rows = np.arange(len(slots))[:, None]
        t_lo, t_hi = stamps[rows, lo], stamps[rows, hi]
        have_lo = after >= first_valid[:, None]
        have_hi = (after + 1 <= self.capacity - 1) & (after + 1 >= first_valid[:, None])
        span = np.maximum(t_hi - t_lo, 1)
        w = np.clip((times_ns[None, :] - t_lo) / span, 0.0, 1.0)
        s_lo, s_hi = states[rows, lo], states[rows, hi]
        both = have_lo & have_hi
        out = np.where(both[..., None], s_lo + (s_hi - s_lo) * w[..., None], 0.0)
        # yaw interpolates on the circle
        dyaw = (s_hi[..., 4] - s_lo[..., 4] + np.pi) % (2 * np.pi) - np.pi
        out[..., 4] = np.where(both, s_lo[..., 4] + dyaw * w, 0.0)
        near_lo = have_lo & (np.abs(times_ns[None, :] - t_lo) <= tolerance_ns)
        near_hi = have_hi & (np.abs(t_hi - times_ns[None, :]) <= tolerance_ns)
        only_lo = ~both & near_lo
        only_hi = ~both & ~near_lo & near_hi
        out[only_lo] = s_lo[only_lo]
        out[only_hi] = s_hi[only_hi]
        return out, both | only_lo | only_hi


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


class RollingAccuracy:
    """Realized ADE/FDE of past predictions once their future has been observed."""

    def __init__(self, window: int = 500):
        self.ade = deque(maxlen=window)
        self.fde = deque(maxlen=window)
        self.total = np.zeros(3)  # ADE sum, FDE sum, count since start (or since the last reset)

    def add(self, ade: np.ndarray, fde: np.ndarray) -> None:
        self.ade.extend(ade.tolist())
        self.fde.extend(fde.tolist())
        self.total += (ade.sum(), fde.sum(), ade.size)

    def cumulative(self) -> tuple[float, float, int]:
        if not self.total[2]:
            return math.nan, math.nan, 0
        return self.total[0] / self.total[2], self.total[1] / self.total[2], int(self.total[2])

    def summary(self) -> tuple[float, float, int]:
        if not self.ade:
            return math.nan, math.nan, 0
        return float(np.mean(self.ade)), float(np.mean(self.fde)), len(self.ade)


def paths_to_map(local: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    return np.stack([origin[:, 0:1] + c * local[..., 0] - s * local[..., 1],
                     origin[:, 1:2] + s * local[..., 0] + c * local[..., 1]], -1)


def path_kinematics(paths: np.ndarray, first_yaw: np.ndarray, first_velocity: np.ndarray):
    """Yaw from consecutive points (held where the vehicle barely moves) and velocity per point."""
    step = np.diff(paths, axis=1)
    velocities = np.concatenate([first_velocity[:, None], step / STEP_S], axis=1)
    moving = np.linalg.norm(step, axis=-1) > 0.02
    yaw = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), np.nan)
    yaw = np.concatenate([first_yaw[:, None], yaw], axis=1)
    # hold the previous yaw where the step is too short to define one
    index = np.where(np.isfinite(yaw), np.arange(yaw.shape[1])[None], 0)
    index = np.maximum.accumulate(index, axis=1)
    return np.take_along_axis(yaw, index, 1), velocities


class Predictor:
    """Per tick: pick targets, build their graphs and crops, one forward pass, back to ``map``."""

    def __init__(self, model: ReCoG, raster: MapRaster | None = None, radius_m: float = 20.0,
                 min_history_steps: int = 10, fallback: str = "constant_velocity", max_targets: int = 0,
                 target_agent_types: tuple[str, ...] = ("car",), history_timeout_s: float = 1.0,
                 device: str = "cpu", inference_threads: int = 1):
        self.model = model.to(device).eval()
        self.config = model.config
        self.device = device
        # CUDA runs one forward; on the CPU each thread runs one shard of the targets
        self.inference_threads = max(1, int(inference_threads)) if torch.device(device).type == "cpu" else 1
        self._pool = (ThreadPoolExecutor(self.inference_threads - 1, thread_name_prefix="recog_forward")
                      if self.inference_threads > 1 else None)
        self.raster = raster
        self.radius_m = radius_m
        self.min_history_steps = min_history_steps
        self.fallback = fallback
        self.max_targets = max_targets
        self.target_agent_types = tuple(target_agent_types)
        capacity = self.config.th + self.config.tf + 20
        self.buffers = HistoryBuffers(capacity=capacity, timeout_s=history_timeout_s)
        self.pending: deque[tuple[int, list[str], np.ndarray, np.ndarray]] = deque()
        self.accuracy = RollingAccuracy()
        self.cv_accuracy = RollingAccuracy()

    def warm_up(self) -> None:
        """One throw-away forward pass (in every inference thread) so that lazy allocations and
        per-thread start-up do not land on the first tick."""
        c = self.config
        targets = MIN_TARGETS_PER_SHARD * self.inference_threads
        patches = np.zeros((targets, 160, 160), np.float32) if c.variant == "GH" else None
        self._forward(np.zeros((targets, c.th, 5), np.float32), np.zeros((targets, c.th, 5), np.float32),
                      np.ones(targets, np.int64), patches)

    def close(self) -> None:
        """Stop the inference threads (the node calls this when it is destroyed)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
            self.inference_threads = 1

    def _forward(self, target_hist: np.ndarray, neighbour_hist: np.ndarray, counts: np.ndarray,
                 patches: np.ndarray | None) -> np.ndarray:
        """(B, Tf, 2) model paths in each target's frame: the targets in contiguous shards, one
        batched graph and forward pass per shard, shard 0 on the calling thread."""
        b = len(counts)
        shards = max(1, min(self.inference_threads, b // MIN_TARGETS_PER_SHARD))
        bounds = np.linspace(0, b, shards + 1).round().astype(np.int64)
        rows = np.concatenate([[0], np.cumsum(counts)])[bounds]   # neighbour rows are grouped by target

        def forward(k: int) -> np.ndarray:
            lo, hi = bounds[k], bounds[k + 1]
            graph = build_graph_batch(self.config, target_hist[lo:hi], neighbour_hist[rows[k]:rows[k + 1]],
                                      counts[lo:hi], None if patches is None else patches[lo:hi], self.device)
            with torch.inference_mode():
                return self.model(graph).cpu().numpy()

        if shards == 1:
            return forward(0)
        others = [self._pool.submit(forward, k) for k in range(1, shards)]
        first = forward(0)
        return np.concatenate([first] + [future.result() for future in others])

    def observe(self, label: str, agent: str, stamp_ns: int, x, y, vx, vy, yaw) -> str:
        outcome = self.buffers.add(label, agent, stamp_ns, (x, y, vx, vy, yaw))
        if outcome == "reset":  # predictions made before the jump can never be scored
            self.pending.clear()
        return outcome

    def complete_stamp(self) -> int | None:
        """The newest stamp whose update looks complete.

        Objects arrive one message each; a tick can fall between the first and the last message
        of one update. If an object seen one step before the newest stamp has not reported at the
        newest stamp yet, predict at the previous stamp, where every object is known.
        """
        b = self.buffers
        if b.newest_ns is None or not b.slot_of:
            return b.newest_ns
        previous = b.newest_ns - STEP_NS
        return previous if np.any(b.last_stamps(b.active()) == previous) else b.newest_ns

    def tick(self, now_ns: int | None = None) -> TickResult:
        clock = time.perf_counter
        t0 = clock()
        timings = {}
        buffers = self.buffers
        now_ns = self.complete_stamp() if now_ns is None else now_ns
        tf = self.config.tf
        empty = TickResult(now_ns or 0, [], np.zeros((0, tf + 1, 2)), np.zeros((0, tf + 1)),
                           np.zeros((0, tf + 1, 2)), np.zeros(0, bool), timings, len(buffers))
        if now_ns is None:
            return empty
        buffers.prune(now_ns)
        slots = buffers.active()
        if slots.size == 0:
            self._score(now_ns, None, None)
            empty.tracks_held = 0
            return empty
        th = self.config.th
        grid = now_ns - np.arange(th - 1, -1, -1, dtype=np.int64) * STEP_NS
        history, valid = buffers.resample(slots, grid)          # (S, th, 5), (S, th)
        present = valid[:, -1]
        timings["buffers_ms"] = (clock() - t0) * 1e3

        t1 = clock()
        agents = np.array([buffers.agent[s] for s in slots])
        labels = np.array([buffers.labels[s] for s in slots])
        is_type = np.isin(agents, self.target_agent_types)
        steps = _trailing_true(valid)
        candidates = np.flatnonzero(present & is_type)
        if self.max_targets and candidates.size > self.max_targets:
            # most recently updated first; ties broken by label for determinism
            last_stamp = buffers.last_stamps(slots[candidates])
            order = np.lexsort((labels[candidates], -last_stamp))
            over = candidates[order[self.max_targets:]]
            candidates = candidates[order[:self.max_targets]]
        else:
            over = np.zeros(0, np.int64)
        use_model = candidates[steps[candidates] >= self.min_history_steps]
        use_cv = np.setdiff1d(candidates, use_model)
        if self.fallback == "constant_velocity":
            use_cv = np.concatenate([use_cv, over])
        else:
            use_cv = np.zeros(0, np.int64)
        current = history[:, -1]
        heading = target_heading(current[:, 2], current[:, 3], current[:, 4])

        # neighbours of each model target among the present objects (KD-tree, not all pairs)
        present_index = np.flatnonzero(present)
        local_paths = np.zeros((0, tf, 2))
        if use_model.size:
            tree = cKDTree(current[present_index, :2])
            hits = tree.query_ball_point(current[use_model, :2], self.radius_m, return_sorted=True)
            counts = np.fromiter((len(h) for h in hits), np.int64, len(hits))
            flat = present_index[np.fromiter((j for h in hits for j in h), np.int64, int(counts.sum()))]
            owner = np.repeat(np.arange(use_model.size), counts)
            keep = flat != use_model[owner]
            flat, owner = flat[keep], owner[keep]
            counts = np.bincount(owner, minlength=use_model.size)
            origin = current[use_model, :2]
            target_hist = _fill_back(history[use_model], valid[use_model])
            target_local = to_local(target_hist, origin, heading[use_model])
            nbr_local = to_local(history[flat], origin[owner], heading[use_model][owner])
            nbr_local[~valid[flat]] = 0.0
            timings["graph_ms"] = (clock() - t1) * 1e3
            t2 = clock()
            patches = None
            if self.config.variant == "GH":
                if self.raster is not None:
                    patches = self.raster.crops(origin[:, 0], origin[:, 1], heading[use_model])
                else:
                    patches = np.zeros((use_model.size, 160, 160), np.float32)
            timings["map_ms"] = (clock() - t2) * 1e3
            t3 = clock()
            local_paths = self._forward(target_local.astype(np.float32), nbr_local.astype(np.float32), counts,
                                        patches).astype(np.float64)
            timings["forward_ms"] = (clock() - t3) * 1e3
        t4 = clock()
        chosen = np.concatenate([use_model, use_cv]).astype(np.int64)
        origin = current[chosen, :2]
        cv_local = _cv_local(tf)
        cv_paths_map = origin[:, None, :] + current[chosen, None, 2:4] * cv_local[None, :, None]
        future = np.concatenate([paths_to_map(local_paths, current[use_model, :2], heading[use_model]),
                                 cv_paths_map[use_model.size:]]) if chosen.size else np.zeros((0, tf, 2))
        paths = np.concatenate([origin[:, None, :], future], axis=1)
        yaws, velocities = path_kinematics(paths, current[chosen, 4], current[chosen, 2:4])
        result = TickResult(now_ns, labels[chosen].tolist(), paths, yaws, velocities,
                            np.arange(chosen.size) >= use_model.size, timings, len(buffers))
        self._score(now_ns, result, np.concatenate([origin[:, None, :], cv_paths_map], axis=1))
        timings["output_ms"] = (clock() - t4) * 1e3
        timings["total_ms"] = (clock() - t0) * 1e3
        return result

    def _score(self, now_ns: int, result: TickResult | None, cv_paths) -> None:
        """Realized ADE/FDE of predictions made Tf steps ago, against the observed future."""
        tf = self.config.tf
        if result is not None and result.labels:
            model_rows = ~result.fallback
            self.pending.append((now_ns, [l for l, m in zip(result.labels, model_rows) if m],
                                 result.paths[model_rows, 1:], cv_paths[model_rows, 1:]))
        while self.pending and self.pending[0][0] + tf * STEP_NS <= now_ns:
            stamp, labels, predicted, cv = self.pending.popleft()
            slots_now = [self.buffers.slot_of.get(l) for l in labels]
            keep = [i for i, s in enumerate(slots_now) if s is not None]
            if not keep:
                continue
            times = stamp + np.arange(1, tf + 1, dtype=np.int64) * STEP_NS
            truth, covered = self.buffers.resample(np.array([slots_now[i] for i in keep]), times)
            complete = covered.all(axis=1)
            if not complete.any():
                continue
            rows = np.array(keep)[complete]
            for store, paths in ((self.accuracy, predicted), (self.cv_accuracy, cv)):
                error = np.linalg.norm(paths[rows] - truth[complete, :, :2], axis=-1)
                store.add(error.mean(axis=1), error[:, -1])


_ROW_SPAN = 1 << 40  # ns (about 18 min): stamps are clipped to +-this around the grid


def _last_at_or_before(stamps: np.ndarray, times_ns: np.ndarray) -> np.ndarray:
    """(S, T) index of each row's last stamp <= each grid time (-1 if none); rows are sorted.

    One searchsorted over all rows at once, O(S T log(S C)) instead of comparing every stamp with
    every grid time: each row's stamps, relative to the grid, are clipped to +-_ROW_SPAN (which
    keeps their order against any grid time) and shifted into a band of their own.
    """
    rows, capacity = stamps.shape
    if rows == 0 or times_ns.size == 0:
        return np.zeros((rows, times_ns.size), np.int64)
    base = int(times_ns.min())
    if int(times_ns.max()) - base >= _ROW_SPAN or rows >= 1 << 20:  # not the node's 3-5 s grids
        return (stamps[:, None, :] <= times_ns[None, :, None]).sum(-1) - 1
    band = np.arange(rows, dtype=np.int64)[:, None] * (4 * _ROW_SPAN)
    keys = (np.clip(stamps - base, -_ROW_SPAN, _ROW_SPAN) + band).ravel()
    found = np.searchsorted(keys, (times_ns[None, :] - base) + band, side="right")
    return found - np.arange(rows, dtype=np.int64)[:, None] * capacity - 1


def _trailing_true(valid: np.ndarray) -> np.ndarray:
    """Length of the run of True at the end of each row."""
    reversed_ = valid[:, ::-1]
    first_false = np.where(reversed_.all(1), valid.shape[1], np.argmin(reversed_, axis=1))
    return first_false


def _fill_back(history: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Missing early states of a short history: extrapolated back at the earliest velocity."""
    if valid.all():
        return history
    out = history.copy()
    steps = _trailing_true(valid)
    th = history.shape[1]
    for row in np.flatnonzero(steps < th):  # few rows: only targets younger than Th
        first = th - steps[row]
        earliest = history[row, first]
        back = (np.arange(first, 0, -1) * STEP_S)[:, None]
        out[row, :first, :2] = earliest[:2] - earliest[2:4] * back
        out[row, :first, 2:] = earliest[2:]
    return out


def _cv_local(tf: int) -> np.ndarray:
    return np.arange(1, tf + 1) * STEP_S
