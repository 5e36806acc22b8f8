"""
Input time: when input was last seen, and when the input counts as quiet. One owner for both.

Two decisions hang on the input having stopped, both on steady time (a bag that pauses or ends
stops the ROS clock, not the wall clock):

- an open update is complete once no input came for ``QUIET_PERIODS`` periods (``updates``);
- objects not heard of for ``history_timeout_s`` are forgotten once no input came for that long
  (``core``; by message stamps they time out anyway).

Input counts as quiet from the later of two times: the newest arrival of any input (every
message the node receives, judged or not; or each observation handed to the core), and the end
of the last work the node did (a tick that published, a step that drained input). While the
node works, input may wait for it, so that time cannot count as quiet. A process that did not run
at all for a while (an overloaded host, a stopped process) has no idea what arrived meanwhile:
:meth:`InputClock.stalled` makes the input count as heard of now, until later steps have seen
what came.

``/diagnostics`` reads the input's age from here too, and the latency of the last output.
"""
from __future__ import annotations

import math
import time
from typing import Callable

QUIET_PERIODS = 3  # no input for this many periods: the open update is over
STALL_PERIODS = 3  # the tick worker woke this many periods late: the process did not run


class InputClock:
    """The steady times of the newest input and of the end of the newest work (see the module)."""

    def __init__(self, now: Callable[[], float] = time.monotonic):
        """``now`` is the steady clock, in seconds (tests drive a fake one)."""
        self.now = now
        self.started_s = now()
        self.last_arrival_s: float | None = None  # the newest input of any kind
        self.work_end_s: float | None = None      # the end of the newest work
        self.stalls = 0                           # steps that found the process had not run
        self._resting_since_s: float | None = None  # the tick worker went to wait

    def start(self) -> None:
        """Count the input's age from now (the node is up; before, it was loading its model)."""
        self.started_s = self.now()

    def arrived(self, at_s: float | None = None) -> float:
        """Note an input's arrival (default: now); return its time."""
        at_s = self.now() if at_s is None else at_s
        if self.last_arrival_s is None or at_s > self.last_arrival_s:
            self.last_arrival_s = at_s
        return at_s

    def worked(self) -> None:
        """Note the end of work during which input may have waited: quiet counts from now."""
        now = self.now()
        if self.work_end_s is None or now > self.work_end_s:
            self.work_end_s = now

    def stalled(self) -> None:
        """Note that the process did not run for several periods: nothing counts as quiet yet."""
        self.stalls += 1
        self.worked()

    def resting(self) -> None:
        """Note that the tick worker goes to wait for its next period."""
        self._resting_since_s = self.now()

    def woke_late(self, period_s: float) -> bool:
        """
        Whether the tick worker, waking now, waited over ``STALL_PERIODS`` periods.

        It waits a period at most: a longer gap means this process did not run (an overloaded
        host, a stopped process), not that the input was quiet.
        """
        since = self._resting_since_s
        return since is not None and self.now() - since > STALL_PERIODS * period_s

    def quiet_since(self) -> float | None:
        """Return the steady time from which the input counts as quiet (None: no input yet)."""
        if self.last_arrival_s is None:
            return None
        return max(self.last_arrival_s, self.work_end_s or -math.inf)

    def quiet_for(self) -> float:
        """Seconds the input has been quiet (infinite before any input)."""
        since = self.quiet_since()
        return math.inf if since is None else self.now() - since

    def update_over(self, period_s: float) -> bool:
        """Whether no input came for ``QUIET_PERIODS`` periods: the open update is complete."""
        return self.quiet_for() >= QUIET_PERIODS * period_s

    def input_age(self) -> float:
        """Seconds since the newest input arrived (since start-up before any): diagnostics."""
        newest = self.last_arrival_s if self.last_arrival_s is not None else self.started_s
        return self.now() - newest

    def latency_ms(self) -> float:
        """Milliseconds from the newest input's arrival to now (nan before any input)."""
        if self.last_arrival_s is None:
            return math.nan
        return (self.now() - self.last_arrival_s) * 1e3
