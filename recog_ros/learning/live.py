"""
Live site adaptation: the samples a node's own traffic gives, and the process that learns them.

The node hands every accepted observation to the worker (:func:`worker_main`, a process of its
own at the lowest priority, one thread of arithmetic) as rows of :data:`ROW_FIELDS`.
:class:`SampleRecorder` turns them into samples once a target's future has been seen, through
:func:`samples.build_recording_samples`, the code of ``recog dataset``: a recording streamed in
gives the samples the dataset builds from its file. :class:`SampleStore` keeps them within a
memory cap, the oldest evicted first; its newest slice in time validates.

A round fine-tunes a copy of the live model on the older samples and scores both on the newest
slice, which neither trained on. The candidate is accepted only when it is finite and better than
the live model by the margin; it is then written whole (``save_checkpoint``) to the adaptation
folder with a summary, and the node is told its path. The node loads and prepares it off the
tick and swaps it in between two ticks.
"""
from __future__ import annotations

import copy
import json
import os
from pathlib import Path
import queue
import signal
import threading
import time

import numpy as np

from .adaptation import LEARNING_RATE
from .samples import build_recording_samples, SampleSet
from ..common.frames import STEP_S
from ..data.interaction.tracks import AGENT_TYPES, CAR, Tracks

ROW_FIELDS = ("frame", "track", "agent", "x", "y", "vx", "vy", "psi")
MODEL_FILE, SUMMARY_FILE = "site.pt", "site.json"
STRIDE_S = 1.0             # between anchor frames of the live samples
VALIDATION_SHARE = 0.2     # the newest fifth of the store, in time
MIN_SAMPLES = 2000         # before the first round
NEW_SAMPLES = 1000         # between rounds
ROUND_STEPS = 300          # batches of 64 per round (one pass over ~19k samples)
MARGIN = 0.02              # a candidate must be this much better (relative) on validation
SAMPLE_EVERY_S = 2.0       # how often the recorder is asked for finished samples


def agent_index(agent: str) -> int:
    """Return the dataset's agent type of a node agent type (cars are targets, others not)."""
    return CAR if agent == "car" else AGENT_TYPES.index("pedestrian/bicycle")


class SampleRecorder:
    """Observation rows in; every sample whose Th + Tf frames have been seen out, once."""

    def __init__(self, th: int, tf: int, stride_s: float = STRIDE_S):
        self.th, self.tf = th, tf
        self.stride_frames = max(int(round(stride_s / STEP_S)), 1)
        self._chunks: list[np.ndarray] = []
        self.next_anchor: int | None = None  # the first anchor frame not sampled yet

    def add(self, rows: np.ndarray) -> None:
        if len(rows):
            self._chunks.append(np.asarray(rows, np.float64).reshape(-1, len(ROW_FIELDS)))

    def take(self) -> dict[str, np.ndarray] | None:
        """Build the samples whose window is complete now; None while there are none."""
        if not self._chunks:
            return None
        rows = np.concatenate(self._chunks)
        frames = rows[:, 0].astype(np.int64)
        if self.next_anchor is None:
            self.next_anchor = int(frames.min()) + self.th - 1
        # the newest frame may still be arriving (a tracker sends its objects one by one):
        # the frames before it are complete
        last_anchor = int(frames.max()) - 1 - self.tf
        if last_anchor < self.next_anchor:
            self._chunks = [rows]
            return None
        window = (frames >= self.next_anchor - self.th + 1) & (frames <= last_anchor + self.tf)
        arrays = build_recording_samples(rows_to_tracks(rows[window]), self.th, self.tf,
                                         self.stride_frames)
        self.next_anchor = last_anchor + 1
        # keep what the histories of the next anchors still need
        self._chunks = [rows[frames >= self.next_anchor - self.th + 1]]
        return arrays if arrays["target_hist"].shape[0] else None


def recording_rows(tracks: Tracks) -> np.ndarray:
    """Observation rows of a recording, frame by frame, as a tracker would send them."""
    order = np.lexsort((tracks.track_id, tracks.frame_id))
    return np.stack([tracks.frame_id, tracks.track_id, tracks.agent_type, tracks.x, tracks.y,
                     tracks.vx, tracks.vy, tracks.headings], 1)[order].astype(np.float64)


def rows_to_tracks(rows: np.ndarray) -> Tracks:
    """Tracks of observation rows, sorted, the last row of a (track, frame) pair kept."""
    track = rows[:, 1].astype(np.int64)
    frame = rows[:, 0].astype(np.int64)
    order = np.lexsort((np.arange(len(rows)), frame, track))
    rows, track, frame = rows[order], track[order], frame[order]
    last = np.ones(len(rows), bool)
    last[:-1] = (track[1:] != track[:-1]) | (frame[1:] != frame[:-1])
    rows, track, frame = rows[last], track[last], frame[last]
    n = len(rows)
    nan = np.full(n, np.nan)
    return Tracks(source="live", case_id=np.full(n, -1, np.int64), track_id=track,
                  frame_id=frame, timestamp_ms=frame * int(round(STEP_S * 1000)),
                  agent_type=rows[:, 2].astype(np.int8), x=rows[:, 3], y=rows[:, 4],
                  vx=rows[:, 5], vy=rows[:, 6], psi=rows[:, 7], length=nan, width=nan,
                  line=np.arange(n, dtype=np.int64))


class SampleStore:
    """Samples within ``cap_bytes``, oldest evicted first; the newest slice validates."""

    def __init__(self, cap_bytes: int):
        self.cap_bytes = cap_bytes
        self._parts: list[dict[str, np.ndarray]] = []
        self.evicted = 0
        self.added = 0

    @staticmethod
    def _bytes(part: dict) -> int:
        return sum(v.nbytes for v in part.values())

    @property
    def nbytes(self) -> int:
        return sum(self._bytes(p) for p in self._parts)

    def __len__(self) -> int:
        return sum(int(p["target_hist"].shape[0]) for p in self._parts)

    def add(self, part: dict[str, np.ndarray]) -> None:
        self._parts.append(part)
        self.added += int(part["target_hist"].shape[0])
        while len(self._parts) > 1 and self.nbytes > self.cap_bytes:
            self.evicted += int(self._parts.pop(0)["target_hist"].shape[0])
        if self._parts and self.nbytes > self.cap_bytes:  # one part alone over the cap
            self.evicted += int(self._parts.pop(0)["target_hist"].shape[0])

    def oldest_frame(self) -> int | None:
        return int(self._parts[0]["frame_id"].min()) if self._parts else None

    def split(self, th: int, tf: int, raster, validation: float = VALIDATION_SHARE
              ) -> tuple[SampleSet, SampleSet] | None:
        """(train, validation): the newest share by anchor frame, Th + Tf frames apart."""
        if not self._parts:
            return None
        merged = {k: np.concatenate([p[k] for p in self._parts]) for k in self._parts[0]}
        merged["scenario_index"] = np.zeros(merged["target_hist"].shape[0], np.int32)
        samples = SampleSet.from_arrays(merged, ["live"], [raster], {"part": "live"})
        frames = samples.frame_id
        cut = np.quantile(frames, 1.0 - validation)
        train = np.flatnonzero(frames + tf < cut - th + 1)
        held = np.flatnonzero(frames >= cut)
        if not train.size or not held.size:
            return None
        return samples.subset(train), samples.subset(held)


def accept(candidate_ade: float, live_ade: float, margin: float = MARGIN) -> bool:
    """Whether a candidate goes live: finite, and better than the live model by the margin."""
    return bool(np.isfinite(candidate_ade) and candidate_ade < live_ade * (1.0 - margin))


def start_worker(setup: dict):
    """
    Start :func:`worker_main` in a process of its own: (process, inbox, outbox).

    ``spawn``, not fork: the caller may hold DDS and inference threads a fork would copy
    half-way.
    """
    import multiprocessing
    context = multiprocessing.get_context("spawn")
    inbox, outbox = context.Queue(), context.Queue()
    process = context.Process(target=worker_main, name="recog_adaptation",
                              args=(inbox, outbox, setup), daemon=True)
    process.start()
    return process, inbox, outbox


def lowest_priority() -> str:
    """
    Put this process below every other: SCHED_IDLE where Linux has it, else nice 19.

    An idle-class thread runs only on a core nothing else wants, and is preempted at once when
    the node's tick wakes; a nice 19 one still takes its share of a busy core. Threads made
    afterwards (the inbox reader, torch's) inherit it. Returns which one was applied.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "SCHED_IDLE"
    except (AttributeError, OSError):
        pass
    try:
        os.nice(19)
        return "nice 19"
    except OSError:
        return "default"


def worker_main(inbox, outbox, setup: dict) -> None:
    """
    Run the adaptation process: samples, rounds, accepted checkpoints (see the module).

    ``setup``: ``live`` (the checkpoint to start from), ``folder`` (where accepted ones go),
    ``cap_bytes``, ``margin``, ``site`` (and, for tests and the bench, the round sizes). Messages
    in: ``("rows", array)``, ``("raster", MapRaster)``, ``("reset", None)`` (the node's time base
    changed: sampling starts again), ``("stop", None)``. Messages out: ``("status", dict)`` after
    each sampling and round, ``("accepted", path, summary)``.
    """
    import torch

    from .train import augmentation_of, fit, top_weight_of, validation_ade
    from ..model.checkpoint import load_checkpoint, save_checkpoint

    lowest_priority()
    # the node stops it; a Ctrl-C to the terminal's process group must not print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    live, payload = load_checkpoint(setup["live"])
    config = live.config
    augmentation = augmentation_of(payload)
    recorder = SampleRecorder(config.th, config.tf, setup.get("stride_s", STRIDE_S))
    store = SampleStore(setup["cap_bytes"])
    state = {"raster": None, "stop": False}
    lock = threading.Lock()
    folder = Path(setup["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    for partial in folder.glob(f".{MODEL_FILE}.*.partial"):  # a save cut short by a kill
        partial.unlink(missing_ok=True)
    status = {"samples": 0, "rounds": 0, "accepted": 0, "evicted": 0,
              "last_live_ade_m": None, "last_candidate_ade_m": None, "state": "collecting"}

    def receive() -> None:  # drains the inbox while a round trains, so the node never waits
        while not state["stop"]:
            try:
                kind, value = inbox.get(timeout=0.5)
            except queue.Empty:
                continue
            with lock:
                if kind == "rows":
                    recorder.add(value)
                elif kind == "raster":
                    state["raster"] = value
                elif kind == "reset":  # the node's time base changed (a bag loop, a new clock)
                    recorder.__init__(config.th, config.tf, setup.get("stride_s", STRIDE_S))
                elif kind == "stop":
                    state["stop"] = True

    threading.Thread(target=receive, daemon=True).start()
    rng = np.random.default_rng(setup.get("seed", 0))
    sampled_at, trained_at = 0.0, 0
    while not state["stop"]:
        time.sleep(0.2)
        if time.monotonic() - sampled_at < SAMPLE_EVERY_S:
            continue
        sampled_at = time.monotonic()
        with lock:
            part = recorder.take()
            raster = state["raster"]
        if part is not None:
            store.add(part)
        status.update(samples=len(store), evicted=store.evicted, store_bytes=store.nbytes)
        needs_map = config.variant == "GH" and raster is None
        ready = (len(store) >= setup.get("min_samples", MIN_SAMPLES)
                 and store.added - trained_at >= setup.get("new_samples", NEW_SAMPLES))
        status["state"] = "waiting for a map" if needs_map and ready else (
            "training" if ready else "collecting")
        outbox.put(("status", dict(status)))
        if not ready or needs_map:
            continue
        parts = store.split(config.th, config.tf, raster)
        if parts is None:
            continue
        trained_at = store.added
        train, validation = parts
        live.eval()
        live_ade = validation_ade(live, validation)
        candidate = copy.deepcopy(live).train()
        steps = min(setup.get("round_steps", ROUND_STEPS), max(len(train) // 64, 1))
        index = rng.permutation(len(train))[:steps * 64]
        result = fit(candidate, train, index, validation, lambda *_: None, 1, 64,
                     setup.get("lr", LEARNING_RATE), rng, progress=False,
                     augmentation=augmentation, top_weight=top_weight_of(payload))
        candidate.eval()
        candidate_ade = result["history"][-1]["val_ade"]  # scored by fit on this slice
        status.update(rounds=status["rounds"] + 1, last_live_ade_m=round(live_ade, 4),
                      last_candidate_ade_m=round(candidate_ade, 4),
                      last_round_train=len(train), last_round_validation=len(validation))
        if accept(candidate_ade, live_ade, setup.get("margin", MARGIN)):
            path = folder / MODEL_FILE
            summary = {"site": setup.get("site", ""), "samples": len(train) + len(validation),
                       "train_samples": len(train), "validation_samples": len(validation),
                       "validation_ade_before_m": live_ade, "validation_ade_after_m":
                       candidate_ade, "round": status["rounds"], "adapted_from": setup["live"],
                       "written_unix_s": round(time.time(), 1)}
            save_checkpoint(path, candidate, {**payload.get("data_summary", {}),
                                              "adaptation": summary})
            _write_json(folder / SUMMARY_FILE, summary)
            live = candidate
            status["accepted"] += 1
            outbox.put(("accepted", str(path), summary))
        outbox.put(("status", dict(status)))


def _write_json(path: Path, value: dict) -> None:
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(json.dumps(value, indent=2) + "\n")
    os.replace(partial, path)
