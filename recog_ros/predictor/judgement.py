"""
Input judgement: each observation judged on its own before it enters the history.

An observation is dropped, counted and named (:class:`RejectedObservation`) when it is outside
the physical bounds, behind its object's newest stamp, or too far behind or ahead of the node
clock. A bag that loops shows as the node clock jumping back, or, without a clock, as a whole
update of stamps jumping back together: both reset every object's history. What passes is filed
into the history (``history``) and into the current tracker cycle (``updates``).
"""
from __future__ import annotations

import math
from typing import Callable

from .history import HistoryBuffers
from .input_clock import InputClock
from .parameters import Settings
from .rejections import Rejections
from .updates import UpdateTracker
from ..common.errors import RecogError

JUMP_BACK_NS = 1_000_000_000  # stamps or clock this far back: the source restarted (bag loop)
# agent types a tracker may send; another one is predicted by constant velocity and logged once
KNOWN_AGENT_TYPES = ("car", "truck", "bus", "van", "trailer", "motorcycle", "bicycle",
                     "pedestrian", "pedestrian/bicycle", "animal", "unknown")


class RejectedObservation(RecogError):
    """An observation dropped on its own merits; ``reason`` names the rule, the text the object."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class InputJudge:
    """Judges observations and files the accepted ones (see the module)."""

    def __init__(self, settings: Settings, buffers: HistoryBuffers, updates: UpdateTracker,
                 clock: InputClock, on_reset: Callable[[], None] = lambda: None):
        self.settings = settings
        self.buffers = buffers
        self.updates = updates
        self.clock = clock
        self._on_reset = on_reset
        self.resets = 0
        self.rejections = Rejections()
        self.unknown_types: set[str] = set()
        self.newest_ns: int | None = None       # newest accepted stamp of any object
        self._clock_high_ns: int | None = None  # newest node clock seen
        self._jump_run: list[tuple] = []        # observations far behind newest_ns, in a row

    def reset(self) -> None:
        """Forget every object, the open update and the unscored predictions."""
        self.buffers.clear()
        self.updates.clear()
        self._on_reset()
        self.newest_ns = None
        self._jump_run = []
        self.resets += 1

    def check_clock(self, clock_ns: int | None) -> bool:
        """Reset everything when the node clock jumps back (a bag looped); True if it did."""
        if not clock_ns:
            return False
        high = self._clock_high_ns
        self._clock_high_ns = clock_ns if high is None else max(high, clock_ns)
        if high is None or clock_ns >= high - JUMP_BACK_NS:
            return False
        run = self._jump_run
        self.reset()
        self._clock_high_ns = clock_ns
        for observation in run:  # stamps of the new time base that arrived before the clock
            self._store(*observation)
        return True

    def observe(self, label: str, agent: str, stamp_ns: int, x, y, vx, vy, yaw,
                clock_ns: int | None = None, received_s: float | None = None) -> str:
        """
        Judge and store one observation: 'ok', 'duplicate', 'held' or 'reset'.

        Raises RejectedObservation (naming the object, the field or stamp, and the rule) for an
        observation dropped on its own: outside the physical bounds, behind the object's newest
        stamp, further behind the node clock than ``history_timeout_s`` or ahead of it by more
        than ``future_tolerance_s``. Without a clock, a stamp far behind every object's newest
        is held back: if a whole update's worth of them arrives in a row, the source restarted
        (everything is reset and they are stored); if a normal one comes first, they are
        dropped. Every dropped
        observation is counted in ``rejections``.
        """
        try:
            return self._judge(label, agent, stamp_ns, x, y, vx, vy, yaw, clock_ns, received_s)
        except RejectedObservation as error:
            self.rejections.add(label, error.reason)
            raise

    def _judge(self, label, agent, stamp_ns, x, y, vx, vy, yaw, clock_ns, received_s) -> str:
        s = self.settings
        received_s = self.clock.now() if received_s is None else received_s
        bound = s.max_abs_position_m
        if not (abs(x) <= bound and abs(y) <= bound):
            field_ = "x" if not abs(x) <= bound else "y"
            raise RejectedObservation("out_of_bounds", f"object {label!r}: position {field_} = "
                                      f"{x if field_ == 'x' else y!r} m, beyond +-{bound:g} m")
        if not math.isfinite(yaw):
            raise RejectedObservation("malformed", f"object {label!r}: yaw is {yaw!r} (not "
                                      "finite)")
        if not math.hypot(vx, vy) <= s.max_speed_mps:
            raise RejectedObservation("out_of_bounds", f"object {label!r}: speed "
                                      f"{math.hypot(vx, vy):.4g} m/s, above {s.max_speed_mps:g} "
                                      "m/s")
        if agent not in KNOWN_AGENT_TYPES:
            self.unknown_types.add(agent)
        newest = self.newest_ns
        if not clock_ns and newest is not None and stamp_ns < newest - JUMP_BACK_NS:
            # no clock to judge by: a source restart shows as a whole update of such stamps
            self._jump_run.append((label, agent, stamp_ns, (x, y, vx, vy, yaw), received_s))
            if len(self._jump_run) >= max(2, len(self.updates.expected)):
                run = self._jump_run
                self.reset()
                for observation in run:
                    self._store(*observation)
                return "reset"
            return "held"
        if clock_ns:
            if stamp_ns < clock_ns - self.buffers.timeout_ns:
                raise RejectedObservation("stale", f"object {label!r}: stamp {stamp_ns / 1e9:.3f} "
                                                   "s "
                                          f"is {(clock_ns - stamp_ns) / 1e9:.3f} s behind the "
                                          "node "
                                          f"clock (history_timeout_s {s.history_timeout_s:g})")
            if stamp_ns > clock_ns + s.future_tolerance_s * 1e9:
                raise RejectedObservation("future", f"object {label!r}: stamp "
                                                    f"{stamp_ns / 1e9:.3f} s "
                                          f"is {(stamp_ns - clock_ns) / 1e9:.3f} s ahead of the "
                                          "node "
                                          f"clock (future_tolerance_s {s.future_tolerance_s:g})")
        self.drop_jump_run()
        return self._store(label, agent, stamp_ns, (x, y, vx, vy, yaw), received_s)

    def forget_unheard(self) -> None:
        """
        Forget objects ``history_timeout_s`` behind the newest stamp of any object.

        And, once the input is quiet for that long (the input clock's say), objects not heard of
        for that long on steady time; not by the node clock, which runs on while a busy node
        works through queued input.
        """
        if self.newest_ns is None:
            return
        quiet = self.clock.quiet_for() > self.buffers.timeout_ns / 1e9
        self.buffers.prune(self.newest_ns, self.clock.now() if quiet else None)

    def drop_jump_run(self) -> None:
        """Discard held-back observations (a normal one arrived), counting each one."""
        for observation in self._jump_run:
            self.rejections.add(observation[0], "jumped_back")
        self._jump_run = []

    def _store(self, label, agent, stamp_ns, state, received_s) -> str:
        try:
            outcome = self.buffers.add(label, agent, stamp_ns, state, received_s)
        except OverflowError as error:
            raise RejectedObservation("history_full", str(error)) from None
        if outcome == "out_of_order":
            newest, _ = self.buffers.last_observation(label)
            raise RejectedObservation("out_of_order", f"object {label!r}: stamp "
                                      f"{stamp_ns / 1e9:.3f} s is older than its newest "
                                      "observation "
                                      f"({newest / 1e9:.3f} s)")
        self.newest_ns = stamp_ns if self.newest_ns is None else max(self.newest_ns, stamp_ns)
        if outcome == "ok":
            self.updates.observe(label, stamp_ns)
        return outcome
