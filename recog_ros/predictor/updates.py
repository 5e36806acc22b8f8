"""
Tracker cycles ("updates") from a stream of single-object observations.

A tracker publishes one message per object per cycle, and an asynchronous one stamps the
objects of one cycle up to a period apart. The node predicts per update, not per stamp: every
object of an update is predicted from it, at the update's newest stamp, once.

An update is open until one of these closes it:

- an observation of an object it holds already, or one stamped a period or more after its first
  stamp (the next cycle began);
- at a tick, every object of the previous update has reported in it (a synchronous tracker's
  cycle is complete the moment its last object arrives, so no period of latency is added);
- at a tick, the input is quiet for three periods (``input_clock.InputClock.update_over``: no
  input arrived while the node was free to take it; the input paused, stopped, or a bag ended).
  Steady time, not the ROS clock: while the node still works through queued input, the clock
  runs on, but the update is not over.

Observations stamped inside an update that was closed already (a late member) are kept in the
history, not predicted again; the object is then waited for in the next update like the others.
An update closed at a tick ends at its newest stamp, so that the next cycle of a tracker faster
than the node (up to 30 Hz: several updates per tick, each predicted) or an object joining an
asynchronous stream is never taken for a late member.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from .input_clock import InputClock

MAX_WAITING = 5  # complete updates kept for the next ticks (0.5 s); older ones are skipped


@dataclass
class Update:
    """The objects of one tracker cycle."""

    first_ns: int
    newest_ns: int
    labels: dict[str, int] = field(default_factory=dict)   # label -> its stamp in this update

    def add(self, label: str, stamp_ns: int) -> None:
        self.labels[label] = stamp_ns
        self.first_ns = min(self.first_ns, stamp_ns)
        self.newest_ns = max(self.newest_ns, stamp_ns)


class UpdateTracker:
    """Groups observations into updates and hands out each complete update once."""

    def __init__(self, period_ns: int, clock: InputClock):
        self.period_ns = period_ns
        self.clock = clock
        self.open: Update | None = None
        self.closed: deque[Update] = deque()  # complete, not handed out yet, oldest first
        self.expected: set[str] = set()   # the objects of the last closed update
        self.closed_until_ns: int | None = None
        self.late = 0        # observations of an update closed already
        self.skipped = 0     # complete updates never predicted: a newer one completed first

    def clear(self) -> None:
        self.__init__(self.period_ns, self.clock)

    def observe(self, label: str, stamp_ns: int) -> None:
        """Add an accepted observation (the history holds it already)."""
        if self.closed_until_ns is not None and stamp_ns < self.closed_until_ns:
            self.late += 1
            self.expected.add(label)
            return
        current = self.open
        if current is not None and (label in current.labels
                                    or stamp_ns >= current.first_ns + self.period_ns):
            self._close(min(stamp_ns, current.first_ns + self.period_ns))
            current = None
        if current is None:
            self.open = current = Update(stamp_ns, stamp_ns)
        current.add(label, stamp_ns)

    def _close(self, until_ns: int) -> None:
        update = self.open
        self.open = None
        self.closed.append(update)
        while len(self.closed) > MAX_WAITING:  # the node fell behind: drop the oldest
            self.closed.popleft()
            self.skipped += 1
        self.expected = set(update.labels)
        self.closed_until_ns = max(until_ns, update.newest_ns + 1)

    def take(self, held: set[str]) -> Update | None:
        """
        Return the oldest complete update not handed out yet, or None.

        ``held`` are the objects still tracked: an expected object that timed out is no longer
        waited for. Whether the input is quiet is the clock's to say (see the module). At most
        ``MAX_WAITING`` complete updates wait for the ticks (one closes late when an expected
        object left the scene, and the next one completes at once); older ones are dropped and
        counted in ``skipped``.
        """
        current = self.open
        if current is not None:
            waiting = (self.expected & held) - set(current.labels)
            quiet = self.clock.update_over(self.period_ns / 1e9)
            if (self.expected and not waiting) or quiet:
                # every object reported, or the input paused: whatever comes next belongs to a
                # later cycle, however soon (a 20 Hz tracker's next cycle is 50 ms on; an object
                # rejoining an asynchronous stream may be stamped before first + period)
                self._close(current.newest_ns + 1)
        if not self.closed:
            return None
        return self.closed.popleft()
