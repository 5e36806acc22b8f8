"""Live adaptation's own parts: the sample recorder, the store, the acceptance rule, the worker."""
from __future__ import annotations

import multiprocessing
from pathlib import Path
import queue

import numpy as np
from recog_ros.learning.live import (accept, recording_rows, rows_to_tracks, SampleRecorder,
                                     SampleStore, worker_main)
from recog_ros.learning.samples import build_recording_samples
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import toy_tracks
import torch

TH, TF = 10, 10


def streamed(rows: np.ndarray, chunk: int, th=TH, tf=TF, stride_s=0.5) -> dict:
    recorder = SampleRecorder(th, tf, stride_s)
    parts = []
    for start in range(0, len(rows), chunk):
        recorder.add(rows[start:start + chunk])
        part = recorder.take()
        if part is not None:
            parts.append(part)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_a_recording_streamed_in_gives_the_dataset_samples():
    tracks = toy_tracks(frames=300)
    everything = build_recording_samples(tracks, TH, TF, stride_frames=5)
    # the newest frame counts as complete once a newer one arrives: the stream's last is not
    seen = everything["frame_id"] + TF < tracks.frame_id.max()
    counts = everything["neighbour_count"]
    expected = {k: v[np.repeat(seen, counts)] if k in ("neighbour_hist", "neighbour_mask")
                else v[seen] for k, v in everything.items()}
    rows = recording_rows(tracks)
    for chunk in (7, 40, 1000):  # samples come out as their futures are seen, whatever the pace
        got = streamed(rows, chunk)
        assert got["target_hist"].shape[0] == expected["target_hist"].shape[0] > 50
        for key, value in expected.items():
            np.testing.assert_allclose(got[key], value, atol=1e-9, err_msg=key)


def test_a_duplicate_observation_keeps_the_last():
    rows = recording_rows(toy_tracks(frames=40))
    twice = np.concatenate([rows[:10], rows[:10] + [0, 0, 0, 1, 0, 0, 0, 0]])
    tracks = rows_to_tracks(twice)
    assert len(tracks) == 10
    np.testing.assert_allclose(np.sort(tracks.x), np.sort(rows[:10, 3] + 1))


def test_the_store_evicts_the_oldest_within_its_cap():
    rows = recording_rows(toy_tracks(frames=300))
    samples = streamed(rows, 40)
    parts = [{k: v[i::6] for k, v in samples.items() if k not in (
        "neighbour_hist", "neighbour_mask")} for i in range(6)]
    size = sum(v.nbytes for v in parts[0].values())
    store = SampleStore(cap_bytes=int(3.5 * size))
    for i, part in enumerate(parts):
        part["frame_id"] = part["frame_id"] * 0 + i  # in order of arrival
        store.add(part)
        assert store.nbytes <= store.cap_bytes
    assert store.oldest_frame() == 3 and store.evicted == sum(
        p["target_hist"].shape[0] for p in parts[:3])


def test_a_candidate_goes_live_only_when_finite_and_better_by_the_margin():
    assert accept(0.9, 1.0, margin=0.05)
    assert not accept(0.96, 1.0, margin=0.05)
    assert not accept(float("nan"), 1.0) and not accept(float("inf"), 1.0)


def test_the_worker_accepts_a_better_model_and_writes_it_whole(tmp_path):
    """An untrained model and a stream of toy traffic: the first round must beat it."""
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    context = multiprocessing.get_context("spawn")
    inbox, outbox = context.Queue(), context.Queue()
    setup = {"live": str(start), "folder": str(tmp_path / "site"), "cap_bytes": 64 << 20,
             "margin": 0.0, "min_samples": 100, "new_samples": 100, "round_steps": 20,
             "stride_s": 0.2, "lr": 3e-3}
    process = context.Process(target=worker_main, args=(inbox, outbox, setup), daemon=True)
    process.start()
    try:
        inbox.put(("rows", recording_rows(toy_tracks(frames=300))))
        accepted = None
        while accepted is None:
            message = outbox.get(timeout=120)
            if message[0] == "accepted":
                accepted = message
        path, summary = Path(accepted[1]), accepted[2]
        assert summary["validation_ade_after_m"] < summary["validation_ade_before_m"]
        model, payload = load_checkpoint(path)
        assert payload["data_summary"]["adaptation"]["round"] == 1
        assert (path.parent / "site.json").is_file()
    finally:
        inbox.put(("stop", None))
        process.join(timeout=10)
        if process.is_alive():
            process.terminate()
    try:
        while True:
            outbox.get_nowait()
    except queue.Empty:
        pass
