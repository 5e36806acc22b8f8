"""
``--adapt``: the node's ticks while it learns, against ticks while it does not.

Learning is the worker the node starts (``learning.live``, lowest priority, one thread), given
the bench's scene at once and no pause between rounds, and the shadow a learnt model is judged
by (the model the site started from, on a share of the targets: ``predictor.shadow.SwapWatch``).
The two halves take turns tick by tick, the worker stopped (SIGSTOP) and no shadow for one, the
worker running and the shadow predicting for the other, so both see the same host minute.
"""
from __future__ import annotations

from contextlib import contextmanager
import dataclasses
import os
from pathlib import Path
import queue
import shutil
import signal
import tempfile
import time

from .report import TARGETS
from .ticks import bench_ticks, latency_summary, Variant
from ...common.errors import RecogError
from ...common.evidence import MARGIN
from ...data.raster import MapRaster
from ...learning.live_samples import recording_rows
from ...live import protocol
from ...model.checkpoint import PACKAGED


@contextmanager
def training_worker(checkpoint, tracks, lanelet_map, timeout_s: float = 300.0):
    """
    Run the node's adaptation worker, training round after round on the bench's scene.

    It is the worker the node starts (``learning.live``, lowest priority, one thread), given
    the scene's recording at once and no pause between rounds; this yields its process once
    its first round trains.
    """
    folder = Path(tempfile.mkdtemp(prefix="recog_bench_adapt_"))
    setup = {"live": str(checkpoint or PACKAGED), "adaptation_dir": str(folder), "site": "bench",
             "cap_bytes": 256 << 20, "margin": MARGIN,
             "rounds": {"min_samples": 200, "growth": 0.0}}
    process, inbox, outbox = protocol.start_worker(setup)
    try:
        inbox.put(protocol.Raster(MapRaster.from_lanelet_map(lanelet_map)))
        inbox.put(protocol.Rows(recording_rows(tracks)))
        deadline = time.monotonic() + timeout_s
        state = ""
        while state != "training":
            if time.monotonic() > deadline or not process.is_alive():
                raise RecogError(f"the adaptation worker did not start training "
                                 f"(state {state!r}, alive {process.is_alive()})")
            try:
                message = outbox.get(timeout=1.0)
            except queue.Empty:
                continue
            if isinstance(message, protocol.Status):
                state = message.values.get("state", "")
        yield process
    finally:
        if process.is_alive():
            os.kill(process.pid, signal.SIGCONT)
            process.terminate()
        process.join(timeout=10)
        shutil.rmtree(folder, ignore_errors=True)


def adaptation_pass(row: dict, model, checkpoint, tracks, lanelet_map, ticks: int, device: str,
                    node: Variant) -> None:
    """
    Time the node's ticks without and with learning, taking turns tick by tick.

    The worker is stopped (SIGSTOP) before each tick of the first turn and continued before
    each of the second, so both halves see the same host minute; the second also runs the
    start's shadow, as a node whose site model is live does.
    """
    learning = dataclasses.replace(node, start_shadow=True)
    with training_worker(checkpoint, tracks, lanelet_map) as worker:
        def turn(index: int) -> None:
            os.kill(worker.pid, signal.SIGSTOP if index == 0 else signal.SIGCONT)

        alone, training = bench_ticks(model, tracks, lanelet_map, row["vehicles"], ticks,
                                      device, 0, [node, learning], before_turn=turn)
    # the shadow predicts once the output is out: what it costs the core then, not the latency
    row["adaptation"] = {name: {**latency_summary(part),
                                "after_output_ms": part["breakdown_ms"]["score_ms"]}
                         for name, part in (("alone", alone), ("training", training))}
    ratio = round(training["p95_ms"] / alone["p95_ms"], 3)
    limit = TARGETS["p95_training_vs_alone"]
    row["adaptation"]["p95_training_vs_alone"] = ratio
    row.setdefault("verdicts", []).append(
        f"p95 while learning (the worker training, the start's shadow) {ratio}x the p95 "
        "without: "
        + ("met" if ratio <= limit else "missed") + f" (target {limit}x)")
