"""
The node's tick loop: queued inputs into the core, each complete update predicted and published.

The subscriptions only convert and queue (``inbox``); this loop, in a worker thread of its own
(or called step by step by tests), drains the queue into the core, asks the core for every
complete update not predicted yet, and hands each result to ``publish`` once. Scoring of earlier
predictions and the guard's bookkeeping run after the output is out. The end of each piece of
work, and a stall of the whole process, go to the input clock (``predictor.input_clock``), which
decides when the input counts as quiet.

The worker is supervised: whatever one step raises is caught at the thread's top, logged once
with its traceback and counted (``diagnostics.NodeHealth.worker_failed``); that step's update
is dropped and the next step runs. A loop that fails ``MAX_FAILED_STEPS`` steps in a row cannot
go on, and neither can a thread that ended for any other reason: ``on_fatal`` is called, and
the node's process exits non-zero so that a supervisor restarts it. A live process that
publishes nothing while input flows does not happen.
"""
from __future__ import annotations

from collections import deque
import threading
import time
from typing import Callable

from msg_adapters.markers import marker_array_to_states
from visualization_msgs.msg import MarkerArray

from .diagnostics import NodeHealth
from ..predictor.core import Predictor
from ..predictor.input_clock import InputClock
from ..predictor.judgement import RejectedObservation
from ..predictor.result import TickResult
from ..predictor.updates import MAX_WAITING

MAX_FAILED_STEPS = 50  # steps failed in a row (5 s at 10 Hz): the loop cannot go on


class TickLoop:
    """Drains ``inbox`` into ``core`` and publishes each complete update once (see the module)."""

    def __init__(self, core: Predictor, input_clock: InputClock, health: NodeHealth, inbox: deque,
                 logger, frame: str, clock_ns: Callable[[], int | None],
                 waiting_for_clock: Callable[[], bool],
                 publish: Callable[[TickResult, float], None], period_s: float,
                 on_fatal: Callable[[str], None] = lambda reason: None):
        """``clock_ns`` reads the node clock; ``input_clock`` is the one the core asks."""
        self.core = core
        self.input_clock = input_clock
        self.health = health
        self.inbox = inbox
        self.logger = logger
        self.frame = frame
        self.clock_ns = clock_ns
        self.waiting_for_clock = waiting_for_clock
        self.publish = publish
        self.period_s = period_s
        self.on_fatal = on_fatal
        self.busy = False
        self.requested = threading.Event()
        self.stopping = threading.Event()
        self._step_lock = threading.Lock()
        self._skipped_logged = 0  # updates skipped when the loop last said so
        self._announced_empty = True   # nothing published yet that an empty message must clear
        self._warned: set[str] = set()
        self._thread: threading.Thread | None = None

    def warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.logger.warning(text)

    # ---------------------------------------------------------------- the worker thread
    def start(self) -> None:
        self._thread = threading.Thread(target=self._work, name="recog_tick", daemon=True)
        self._thread.start()

    def request(self) -> None:
        """Wake the worker for a timer tick (counted as skipped while a tick still runs)."""
        if self.busy:
            self.health.stats["ticks_skipped"] += 1
        self.requested.set()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the worker after the tick it runs, if any."""
        self.stopping.set()
        self.requested.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    @property
    def alive(self) -> bool:
        """Whether the worker thread runs (False before ``start`` and after ``stop``)."""
        return self._thread is not None and self._thread.is_alive()

    def _work(self) -> None:
        try:
            self.input_clock.resting()
            while not self.stopping.is_set():
                self.requested.wait(timeout=self.period_s)
                self.requested.clear()
                if not self.stopping.is_set():
                    self.wake()
        except BaseException as error:  # nothing ends this thread unnoticed
            if not self.stopping.is_set():
                self.health.worker_failed("tick", error, self.logger)
                self.on_fatal(f"the tick thread ended: {error!r}")

    def wake(self) -> TickResult | None:
        """
        Step once as the worker does when it wakes, then rest: the wake-up rule, in one place.

        A worker that waited over ``input_clock.STALL_PERIODS`` periods did not run (it waits
        one at most): that step is a stalled one (:meth:`step`).
        """
        result = self.supervised_step(self.input_clock.woke_late(self.period_s))
        self.input_clock.resting()
        return result

    def supervised_step(self, stalled: bool = False) -> TickResult | None:
        """:meth:`step`, with whatever it raises caught, counted and logged (see the module)."""
        try:
            result = self.step(stalled)
        except Exception as error:
            if self.stopping.is_set():  # shutting down: the publishers may be gone already
                return None
            if self.health.worker_failed("tick", error, self.logger) >= MAX_FAILED_STEPS:
                self.on_fatal(f"the tick failed {MAX_FAILED_STEPS} times in a row: {error!r}")
            return None
        self.health.worker_ok("tick")
        return result

    # ---------------------------------------------------------------- one step
    def step(self, stalled: bool = False) -> TickResult | None:
        """
        Drain the queued inputs, predict the newest complete update and publish it once.

        ``stalled``: the worker itself did not run for several periods. Input that arrived in
        that time may still be on its way through the executor, so this step does not call the
        input quiet (``InputClock.stalled``): no object is forgotten and no update closed for
        want of input until a step has seen what came.
        """
        with self._step_lock:
            self.busy = True
            started = time.perf_counter()
            try:
                return self._step(started, stalled)
            finally:
                self.busy = False

    def _step(self, started: float, stalled: bool = False) -> TickResult | None:
        clock = self.clock_ns()
        if clock is None and self.waiting_for_clock():
            self.warn_once("clock", "use_sim_time is true and no /clock has arrived: waiting "
                           "for /clock (inputs are judged by their stamps alone until then)")
        if self.core.check_clock(clock):
            self.logger.warning("the node clock jumped back (bag looped or /clock reset): "
                                "cleared all history")
        drained = self._drain()
        if stalled:
            self.input_clock.stalled()
        results = []
        while True:
            try:
                result = self.core.tick()
            except Exception as error:  # a tick must never take the node down
                self.health.failed(time.monotonic(), error)
                self.logger.error(f"tick failed, publishing no targets: {error!r}",
                                  throttle_duration_sec=2.0)
                return None
            if result is None:
                break
            self._publish(result, started)
            results.append(result)
            change = self.core.score_pending()  # diagnostics and the guard, after the output
            if change is not None:  # one call site per severity: rclpy refuses a change
                if self.core.status().guard == "engaged":
                    self.logger.warning(change)
                else:
                    self.logger.info(change)
            # input may have waited while this tick ran: the next one cannot call it quiet
            self.input_clock.worked()
        self.health.stats["ticks"] += 1
        status = self.core.status()
        self._report_skipped(status.updates_skipped)
        for agent in status.unknown_agent_types:
            self.warn_once(f"type:{agent}", f"unknown agent type {agent!r}: predicted by "
                           "constant velocity")
        if not results and status.tracks_held == 0 and not self._announced_empty:
            # every track timed out: one empty message clears the planner's object list
            last = self.health.last_result
            # after the last update, never at its stamp: a bag that ended stops the clock there
            stamp = (clock or 0) if last is None else max(clock or 0, last.stamp_ns + 1)
            results.append(self.core.empty_result(stamp))
            self._publish(results[-1], started)
        if drained or results:  # input may have waited meanwhile
            self.input_clock.worked()
        return results[-1] if results else None

    def _report_skipped(self, skipped: int) -> None:
        if skipped > self._skipped_logged:
            self.logger.warning(
                f"fell behind the input: skipped {skipped - self._skipped_logged} complete "
                f"update(s) unpredicted, more than {MAX_WAITING} were waiting ({skipped} in all)",
                throttle_duration_sec=2.0)
        self._skipped_logged = skipped  # (history cleared: counts from zero again)

    def _publish(self, result: TickResult, started: float) -> None:
        if self.stopping.is_set():  # the node is shutting down: nothing goes out any more
            return
        self.publish(result, started)
        self._announced_empty = not result.labels
        health = self.health
        health.last_result = result
        health.stats["predictions"] += 1
        elapsed_ms = (time.perf_counter() - started) * 1e3
        if elapsed_ms > self.period_s * 1e3:
            health.stats["overruns"] += 1
        health.last_latency_ms = self.input_clock.latency_ms()
        health.last_tick_ms = elapsed_ms

    # ---------------------------------------------------------------- inputs
    def reject(self, label: str, reason: str, error: Exception) -> None:
        self.core.reject(label, reason)
        self.logger.warning(f"dropped input: {error}", throttle_duration_sec=2.0)

    def _drain(self) -> int:
        """Feed the queued inputs to the core; return how many there were."""
        inbox = self.inbox
        count = len(inbox)
        for _ in range(count):  # what arrived until now; later messages wait for the next
            item, (received, clock) = inbox.popleft()
            if isinstance(item, MarkerArray):
                states, errors = marker_array_to_states(item, self.core.last_observation,
                                                        self.frame)
                for error in errors:
                    self.reject(error.label, "malformed", error)
            else:
                states = (item,)
            for state in states:
                self._observe(state, clock, received)
        return count

    def _observe(self, state, clock: int | None, received: float) -> None:
        try:
            outcome = self.core.observe(state.label, state.agent_type, state.stamp_ns, state.x,
                                        state.y, state.vx, state.vy, state.yaw, clock, received)
        except RejectedObservation as error:
            self.logger.warning(f"dropped input ({error.reason}): {error}",
                                throttle_duration_sec=2.0)
            return
        if outcome == "reset":
            self.logger.warning("every object's stamps jumped back by more than 1 s "
                                "(source restarted): cleared all history")
