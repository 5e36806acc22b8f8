"""Process settings for low-latency CPU inference: the allocator and the inference threads.

glibc's malloc returns large freed blocks to the kernel (mmap / heap trimming) and then takes
them back on the next tick, so every tick page-faults its activations in again (on the 2-core
reference VM this halved the minor faults of a forward-pass loop; docs/benchmarks.md). Raising the
thresholds keeps the tick's working set mapped, the same effect the PyTorch CPU tuning guide gets
from jemalloc or tcmalloc, without a preload. Memory stays bounded: at most ``TRIM_THRESHOLD`` of freed memory
is kept.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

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
    settings = ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD), (_M_TOP_PAD, TOP_PAD))
    if not all(mallopt(option, value) == 1 for option, value in settings):
        return "allocator: glibc mallopt refused the thresholds; left as is"
    return (f"allocator: glibc mmap threshold {MMAP_THRESHOLD >> 20} MiB, trim threshold "
            f"{TRIM_THRESHOLD >> 20} MiB (keeps a tick's working set mapped)")


def default_inference_threads() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


AUTO_INFERENCE_THREADS_MAX = 4  # each shard's Python holds the GIL for a few ms; more shards queue on it


def configure_inference_threads(requested: int) -> tuple[int, str]:
    """How many threads run the model, and torch's intra-op threads to go with them.

    ``requested`` 0 means one per CPU core this process may use, at most
    ``AUTO_INFERENCE_THREADS_MAX``. With more than one thread, each runs its shard of the tick's
    targets with torch (and MKL) at cores // threads intra-op threads, so the shards together use
    every core without oversubscribing them; with one, the single forward pass keeps torch's own
    thread count. On the 2-core reference VM two shards at one intra-op thread each beat one
    forward pass at two (docs/benchmarks.md): small per-step products scale poorly across threads,
    and the sequential GRU gate passes and the Python between operations run on one core. The cap
    and the split on machines with more cores are untested guesses; set ``requested`` to choose.
    Returns (threads, a line for the log).
    """
    import torch
    if requested < 0:
        raise ValueError(f"inference_threads must be >= 0 (0 = one per core), got {requested}")
    cores = default_inference_threads()
    threads = requested or min(cores, AUTO_INFERENCE_THREADS_MAX)
    if threads > 1:
        torch.set_num_threads(max(1, cores // threads))
    return threads, (f"inference: {threads} thread(s), one shard of the targets each, torch at "
                     f"{torch.get_num_threads()} intra-op thread(s)")
