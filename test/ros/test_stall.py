"""
A stall of the node's process, driven through the input clock: frame by frame, what is lost.

The tick loop (``ros.tick_loop.TickLoop``) and a real core run on a fake steady clock and a sim
node clock, as ``/clock`` drives it; no ROS is running and no process is stopped. A tracker sends
five cars every 0.1 s. From 6.0 s the process does not run for 1.6 s (an overloaded host): the
tracker's messages wait in DDS, and at 7.6 s the tick worker wakes before the executor has
handed them over (the worker sees it woke late, a stall); the backlog arrives at the next step,
with the node clock already at 7.6 s (``/clock`` keeps only its newest message).

What the rules say must happen, per frame: every frame before the stall predicted once; the
frames stamped more than ``history_timeout_s`` behind the clock when they arrive (6.0-6.5 s)
rejected as stale, object by object; of the frames after them, all complete at once, the oldest
beyond ``updates.MAX_WAITING`` skipped and counted; the newest predicted; no message empty.
"""
from __future__ import annotations

from collections import deque

from msg_adapters import ObjectState
import numpy as np
import pytest
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.predictor.core import Predictor
from recog_ros.predictor.input_clock import InputClock
from recog_ros.predictor.updates import MAX_WAITING
from recog_ros.ros.diagnostics import NodeHealth
from recog_ros.ros.tick_loop import TickLoop

CARS = 5
PERIOD_S = 0.1
STALL_FROM, RESUME = 60, 76  # frames: the process stops before frame 60 and runs again at 7.6 s
LAST = 90
TIMEOUT_S = 1.0


class Log:
    def __init__(self):
        self.lines = []

    def _line(self, level, text, **_):
        self.lines.append((level, text))

    def info(self, text, **kwargs):
        self._line("info", text)

    def warning(self, text, **kwargs):
        self._line("warning", text)

    def error(self, text, **kwargs):
        self._line("error", text)


class Replay:
    """The node's tick loop and core on a fake steady clock and a sim node clock."""

    def __init__(self, stall_rule: bool):
        self.now = 0.0
        self.node_clock_ns = None
        self.stall_rule = stall_rule
        self.input_clock = InputClock(lambda: self.now)
        if not stall_rule:  # the rule switched off, to show what it prevents
            self.input_clock.woke_late = lambda period_s: False
        self.core = Predictor(ReCoG(ModelConfig(variant="R", th=10, tf=10)), None,
                              min_history_steps=5, history_timeout_s=TIMEOUT_S,
                              clock=self.input_clock)
        self.inbox, self.published = deque(), []
        self.log = Log()
        self.loop = TickLoop(self.core, self.input_clock, NodeHealth(), self.inbox, self.log,
                             "map", lambda: self.node_clock_ns, lambda: False,
                             lambda result, _: self.published.append(result), PERIOD_S)

    def deliver(self, frame: int) -> None:
        """Hand over frame ``frame``'s messages now, as the executor's callbacks do."""
        stamp = frame * 100_000_000
        received = (self.input_clock.arrived(), self.node_clock_ns)
        for car in range(CARS):
            state = ObjectState(f"car/{car}", "car", stamp, 10.0 * frame * PERIOD_S, 4.0 * car,
                                10.0, 0.0, 0.0)
            self.inbox.append((state, received))

    def step(self) -> None:
        """Wake the tick worker by its own rule (``TickLoop.wake``); it steps and rests."""
        self.loop.wake()

    def run(self) -> None:
        self.input_clock.resting()
        for frame in range(STALL_FROM):  # normal operation
            self.now, self.node_clock_ns = frame * PERIOD_S, frame * 100_000_000
            self.deliver(frame)
            self.step()
        self.now, self.node_clock_ns = RESUME * PERIOD_S, RESUME * 100_000_000
        self.step()  # woke late, before the executor delivered anything
        self.now += 0.01
        for frame in range(STALL_FROM, RESUME):  # the backlog, at once
            self.deliver(frame)
        self.step()
        for frame in range(RESUME, LAST):
            self.now, self.node_clock_ns = frame * PERIOD_S, frame * 100_000_000
            self.deliver(frame)
            self.step()


def test_a_stall_loses_exactly_the_stale_and_the_skipped_frames_and_nothing_goes_out_empty():
    replay = Replay(stall_rule=True)
    replay.run()
    published = replay.published
    assert all(result.labels for result in published), "an update went out with no object"
    stamps = [result.stamp_ns // 100_000_000 for result in published]
    assert stamps == sorted(set(stamps))  # in order, none twice
    status = replay.core.status()
    # frames stamped over history_timeout_s behind the node clock when they arrived: stale
    stale = [f for f in range(STALL_FROM, RESUME) if (RESUME - f) * PERIOD_S > TIMEOUT_S + 1e-9]
    # the rest of the backlog completes at once: only the newest MAX_WAITING wait for the ticks
    backlog = [f for f in range(STALL_FROM, RESUME) if f not in stale]
    skipped, kept = backlog[:-MAX_WAITING], backlog[-MAX_WAITING:]
    assert stale == list(range(60, 66)) and skipped == list(range(66, 71))
    assert stamps == list(range(STALL_FROM)) + kept + list(range(RESUME, LAST)), stamps
    assert status.rejected_by_reason == {"stale": CARS * len(stale)}
    assert status.updates_skipped == len(skipped)
    assert replay.input_clock.stalls == 1
    # every frame accounted for, one by one: predicted, rejected object by object, or skipped
    for frame in range(LAST):
        ways = [frame in stamps, frame in stale, frame in skipped]
        assert sum(ways) == 1, (frame, ways)
    assert all(len(result.labels) == CARS for result in published)


def test_without_the_stall_rule_every_object_is_forgotten_and_an_empty_message_goes_out():
    """What the rule prevents (a CI host saw it): the woken worker calls the input quiet."""
    replay = Replay(stall_rule=False)
    replay.run()
    empty = [i for i, result in enumerate(replay.published) if not result.labels]
    assert empty, "the stall went unnoticed: this test would not see the rule fail"
    assert replay.input_clock.stalls == 0


@pytest.mark.parametrize("late_s, stalled", [(0.25, False), (0.35, True)])
def test_the_worker_stalled_when_it_woke_over_three_periods_late(late_s, stalled):
    now = [0.0]
    clock = InputClock(lambda: now[0])
    clock.resting()
    now[0] = late_s
    assert clock.woke_late(PERIOD_S) is stalled


def test_input_counts_as_quiet_from_the_later_of_arrival_and_work():
    now = [10.0]
    clock = InputClock(lambda: now[0])
    assert clock.quiet_for() == np.inf and clock.quiet_since() is None
    clock.arrived()
    now[0] = 10.5
    assert clock.quiet_for() == pytest.approx(0.5)
    clock.worked()  # a tick ran until now: input may have waited meanwhile
    now[0] = 10.6
    assert clock.quiet_for() == pytest.approx(0.1) and not clock.update_over(PERIOD_S)
    now[0] = 10.9
    assert clock.update_over(PERIOD_S)  # three periods without input after the work
    assert clock.input_age() == pytest.approx(0.9)  # the age is the arrival's, not the work's
