"""
How many threads run the model, and torch's intra-op threads beside them.

The predictor cuts a tick's targets into shards, one batched forward pass per thread
(``predictor.forward``); this module decides the split for the cores this process may use.
"""
from __future__ import annotations

import os


def default_inference_threads() -> int:
    """Count the CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# each shard's Python holds the GIL for a few ms; more shards queue on it
AUTO_INFERENCE_THREADS_MAX = 4


def configure_inference_threads(requested: int) -> tuple[int, str]:
    """
    How many threads run the model, and torch's intra-op threads to go with them.

    ``requested`` 0 means one per CPU core this process may use, at most
    ``AUTO_INFERENCE_THREADS_MAX``. With more than one thread, each runs its shard of the tick's
    targets with torch (and MKL) at cores // threads intra-op threads, so the shards together use
    every core without oversubscribing them; with one, the single forward pass keeps torch's own
    thread count. Small per-step products scale poorly across threads, and the sequential GRU
    gate passes and the Python between operations run on one core, so shards use cores better
    (measured in docs/benchmarks.md). The cap and the split on machines with more cores are
    guesses; set ``requested`` to choose.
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
