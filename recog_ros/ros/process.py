"""
Settings of the predictor's process, applied by its entry point (``node.main``), never on import.

The executor the node spins (:func:`make_executor`), and the allocator's thresholds:

glibc's malloc returns large freed blocks to the kernel (mmap / heap trimming) and then takes
them back on the next tick, so every tick page-faults its activations in again. Raising the
thresholds keeps the tick's working set mapped, the effect the PyTorch CPU tuning guide gets from
jemalloc or tcmalloc, without a preload (docs/benchmarks.md measures it). Memory stays bounded:
at most ``TRIM_THRESHOLD`` of freed memory is kept.
"""
from __future__ import annotations

import ctypes
import ctypes.util

MMAP_THRESHOLD = 64 << 20   # blocks below this come from the heap, not fresh mmaps
TRIM_THRESHOLD = 256 << 20  # freed memory kept at the top of the heap before trimming
TOP_PAD = 32 << 20          # extra heap grown per brk, fewer system calls
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # <malloc.h>


def tune_allocator() -> str:
    """Apply the malloc thresholds above; returns a line saying what was done (for the log)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return f"allocator: left as is (no glibc mallopt in {name!r})"
    settings = ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD),
                (_M_TOP_PAD, TOP_PAD))
    if not all(mallopt(option, value) == 1 for option, value in settings):
        return "allocator: glibc mallopt refused the thresholds; left as is"
    return (f"allocator: glibc mmap threshold {MMAP_THRESHOLD >> 20} MiB, trim threshold "
            f"{TRIM_THRESHOLD >> 20} MiB (keeps a tick's working set mapped)")


def make_executor():
    """
    Make rclpy's EventsExecutor where this rclpy has it, else a SingleThreadedExecutor.

    The events executor takes each ready message from a C++ event queue; the single-threaded
    one rebuilds its wait set in Python for every callback, and at a thousand Odometry messages
    per tracker cycle it fell behind and the DDS history dropped messages (docs/design-notes.md).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    return EventsExecutor()
