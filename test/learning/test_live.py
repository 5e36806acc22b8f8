"""Live adaptation's own parts: the sample recorder, the store, the acceptance rule, the worker."""
from __future__ import annotations

import multiprocessing
from pathlib import Path
import queue

import numpy as np
import pytest
from recog_ros.common.evidence import beats
from recog_ros.learning.acceptance import accept_scores
from recog_ros.learning.live import worker_main
from recog_ros.learning.live_samples import (grid_states, recording_rows, SampleRecorder,
                                             SampleStore)
from recog_ros.learning.samples import build_recording_samples
from recog_ros.live import protocol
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
    frames = np.unique(np.round(rows[:10, 0] / 100)).astype(np.int64)
    ids, _, states, covered, _ = grid_states(twice, frames, max_gap_s=0.25)
    got = states[covered]
    assert len(got) == 10
    np.testing.assert_allclose(np.sort(got[:, 0]), np.sort(rows[:10, 3] + 1))


def resampled_rows(rows: np.ndarray, times_ms: np.ndarray) -> np.ndarray:
    """Rows of each track at other stamps: linear between the track's own 10 Hz rows."""
    out = []
    for track in np.unique(rows[:, 1]):
        own = rows[rows[:, 1] == track]
        inside = times_ms[(times_ms >= own[0, 0]) & (times_ms <= own[-1, 0])]
        columns = [np.interp(inside, own[:, 0], own[:, c]) for c in range(3, 8)]
        out.append(np.stack([inside, np.full(inside.size, track),
                             np.full(inside.size, own[0, 2]), *columns], 1))
    merged = np.concatenate(out)
    return merged[np.lexsort((merged[:, 1], merged[:, 0]))]


@pytest.mark.parametrize("stream", ["20 Hz", "jittered"])
def test_a_20_hz_or_jittered_tracker_gives_the_10_hz_samples(stream):
    """The node's resampling brings any tracker's stamps onto the grid the samples are cut on."""
    tracks = toy_tracks(frames=300)
    rows = recording_rows(tracks)
    expected = streamed(rows, 40)
    grid_ms = np.arange(rows[:, 0].min(), rows[:, 0].max() + 1, 100.0)
    if stream == "20 Hz":
        times = np.arange(grid_ms[0], grid_ms[-1] + 1, 50.0)
    else:  # each cycle stamped up to 30 ms off the grid
        times = grid_ms + np.random.default_rng(0).uniform(-30, 30, grid_ms.size)
        times[[0, -1]] = grid_ms[[0, -1]]
    got = streamed(resampled_rows(rows, times), 40 if stream == "jittered" else 80)
    assert got["target_hist"].shape[0] == expected["target_hist"].shape[0] > 50
    tolerance = 1e-9 if stream == "20 Hz" else 2e-2
    for key in ("target_hist", "future", "pose"):
        np.testing.assert_allclose(got[key], expected[key], atol=tolerance, err_msg=key)


def test_a_track_that_jumps_switches_id_or_flips_its_heading_gives_no_sample():
    """Each fault refuses every sample whose target window holds it, counted by reason."""
    tracks = toy_tracks(frames=300)
    rows = recording_rows(tracks)
    frame = np.round(rows[:, 0] / 100).astype(int)
    faulty = rows.copy()
    jumped = (faulty[:, 1] == 1) & (frame == 120)
    faulty[jumped, 3] += 3.0                        # car 1 jumps 3 m for one frame
    flipped = (faulty[:, 1] == 2) & (frame == 200)
    faulty[flipped, 7] += np.pi                     # car 2's heading flips for one frame
    recorder = SampleRecorder(TH, TF, 0.5)
    for start in range(0, len(faulty), 40):
        recorder.add(faulty[start:start + 40])
        recorder.take()
    assert recorder.refused["jump"] > 0 and recorder.refused["yaw_rate"] > 0
    clean = streamed(rows, 40)
    kept = streamed(faulty, 40)
    window = np.arange(-TH + 1, TF + 1)
    for track, bad in ((1, 120), (2, 200)):
        frames = clean["frame_id"][:, None] + window
        touched = (clean["track_id"] == track) & np.isin(frames, bad).any(1)
        assert touched.any()
        assert not ((kept["track_id"] == track)
                    & np.isin(kept["frame_id"][:, None] + window, bad).any(1)).any()
    assert kept["target_hist"].shape[0] == clean["target_hist"].shape[0] - sum(
        recorder.refused.values())


def test_a_gap_in_a_track_or_a_velocity_spike_gives_no_sample():
    """The gap and acceleration refusals, counted by reason, the rest of the tracks kept."""
    rows = recording_rows(toy_tracks(frames=300))
    frame = np.round(rows[:, 0] / 100).astype(int)
    faulty = rows.copy()
    spiked = (faulty[:, 1] == 2) & (frame == 200)
    faulty[spiked, 5] += 3.0                        # car 2's speed jumps 3 m/s for one frame
    gone = (faulty[:, 1] == 1) & (frame >= 150) & (frame < 156)
    faulty = faulty[~gone]                          # car 1 unseen for 0.6 s (the bound: 0.25 s)
    recorder = SampleRecorder(TH, TF, 0.5)
    for start in range(0, len(faulty), 40):
        recorder.add(faulty[start:start + 40])
        recorder.take()
    assert recorder.refused["gap"] > 0 and recorder.refused["acceleration"] > 0, recorder.refused
    assert recorder.refused["jump"] == 0 and recorder.refused["yaw_rate"] == 0, recorder.refused
    kept = streamed(faulty, 40)
    window = np.arange(-TH + 1, TF + 1)
    for track, bad in ((1, 152), (2, 200)):
        assert not ((kept["track_id"] == track)
                    & np.isin(kept["frame_id"][:, None] + window, bad).any(1)).any()
    # every other sample is kept: the only others missing are anchored inside the gap (car 1
    # was no target then; at 0.5 s between anchors at most two of them)
    missing = (streamed(rows, 40)["target_hist"].shape[0] - kept["target_hist"].shape[0]
               - sum(recorder.refused.values()))
    assert 0 <= missing <= 2, missing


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
    assert beats(0.9, 1.0, margin=0.05)
    assert not beats(0.96, 1.0, margin=0.05)
    assert not beats(float("nan"), 1.0) and not beats(float("inf"), 1.0)


def test_a_k_mode_candidate_is_judged_on_its_modes_and_its_most_likely_one():
    live = {"ade": 1.0, "brier_min_fde": 2.0}
    assert accept_scores({"ade": 1.0, "brier_min_fde": 1.8}, live, margin=0.05)
    # better modes, but the published path worse: refused
    assert not accept_scores({"ade": 1.01, "brier_min_fde": 1.5}, live, margin=0.05)
    # a better path, modes not better by the margin: refused
    assert not accept_scores({"ade": 0.8, "brier_min_fde": 1.95}, live, margin=0.05)
    assert not accept_scores({"ade": float("nan"), "brier_min_fde": 1.0}, live)
    # one path: the ADE alone
    assert accept_scores({"ade": 0.9}, {"ade": 1.0}, margin=0.05)


class Worker:
    """The adaptation worker in a process of its own, as the node starts it; its messages."""

    def __init__(self, setup: dict):
        context = multiprocessing.get_context("spawn")
        self.inbox, self.outbox = context.Queue(), context.Queue()
        self.process = context.Process(target=worker_main, args=(self.inbox, self.outbox, setup),
                                       daemon=True)
        self.process.start()
        self.statuses, self.accepted = [], []

    def until(self, done, timeout_s: float = 180.0) -> None:
        """Read messages until ``done(self)`` holds."""
        while not done(self):
            message = self.outbox.get(timeout=timeout_s)
            if isinstance(message, protocol.Status):
                self.statuses.append(message.values)
            elif isinstance(message, protocol.Accepted):
                self.accepted.append(message)

    def rounds(self) -> int:
        return self.statuses[-1].get("rounds", 0) if self.statuses else 0

    def stop(self) -> None:
        self.inbox.put(protocol.Stop())
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.terminate()


def worker_setup(tmp_path, start, **extra) -> dict:
    return {"live": str(start), "adaptation_dir": str(tmp_path / "adapt"), "site": "test",
            "cap_bytes": 64 << 20,
            "margin": 0.02, "rounds": {"min_samples": 100, "growth": 0.0, "max_steps": 30},
            "stride_s": 0.2, "lr": 3e-3, **extra}


def validation_slice(rows: np.ndarray, th=TH, tf=TF):
    """Cut the slice the worker validates on when all of ``rows`` came in one message."""
    recorder = SampleRecorder(th, tf, 0.2)
    recorder.add(rows)
    store = SampleStore(64 << 20)
    store.add(recorder.take())
    return store.split(th, tf, None)[1]


def test_a_better_candidate_goes_live_and_its_file_holds_its_weights(tmp_path):
    """An untrained start and toy traffic: the round's candidate wins, and the file is it."""
    from recog_ros.accel.predict import most_likely_ade
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    rows = recording_rows(toy_tracks(frames=300))
    worker = Worker(worker_setup(tmp_path, start))
    try:
        worker.inbox.put(protocol.Rows(rows))
        worker.until(lambda w: w.accepted)
    finally:
        worker.stop()
    path, summary = Path(worker.accepted[0].path), worker.accepted[0].summary
    assert summary["validation_ade_after_m"] < 0.98 * summary["validation_ade_before_m"]
    saved, payload = load_checkpoint(path)
    assert payload["data_summary"]["adaptation"]["round"] == 1
    assert path == tmp_path / "adapt" / "test" / "models" / "0001.pt"
    assert (path.with_suffix(".json")).is_file() and (path.parents[1] / "site.json").is_file()
    validation = validation_slice(rows)
    assert most_likely_ade(saved, validation) == pytest.approx(
        summary["validation_ade_after_m"], abs=1e-6)  # the winner's weights, not the start's
    assert most_likely_ade(load_checkpoint(start)[0], validation) == pytest.approx(
        summary["validation_ade_before_m"], abs=1e-6)


def test_a_k_mode_candidate_is_judged_by_the_worker_on_its_modes_and_its_most_likely_mode(
        tmp_path):
    """A K = 3 start: the round is judged on brier-minFDE and the most likely mode's ADE."""
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF, modes=3)), {})
    worker = Worker(worker_setup(tmp_path, start))
    try:
        worker.inbox.put(protocol.Rows(recording_rows(toy_tracks(frames=300))))
        worker.until(lambda w: w.rounds() >= 1)
    finally:
        worker.stop()
    judged = worker.statuses[-1]["last_round"]
    assert (judged["validation_brier_min_fde_after_m"]
            < 0.98 * judged["validation_brier_min_fde_before_m"])
    assert judged["validation_ade_after_m"] <= judged["validation_ade_before_m"]
    assert all(0.0 <= judged[f"validation_ece_{when}"] <= 1.0 for when in ("before", "after"))
    # better on both, so the modes' rule passed it; the untrained start passed the slow-queue
    # case by predicting nothing, which the candidate taught by free-flowing toy traffic fails
    assert "validation" not in judged["broken"]


def test_a_candidate_no_better_than_the_live_model_is_refused_and_writes_nothing(tmp_path):
    """Learning rate 0: the candidate is the live model, not better by the margin."""
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    worker = Worker(worker_setup(tmp_path, start, lr=0.0))
    try:
        worker.inbox.put(protocol.Rows(recording_rows(toy_tracks(frames=300))))
        worker.until(lambda w: w.rounds() >= 1)
    finally:
        worker.stop()
    assert worker.statuses[-1]["refusals"] == {"validation": 1} and not worker.accepted
    assert not list((tmp_path / "adapt" / "test" / "models").iterdir())


def drifting(rows: np.ndarray, lateral_mps: float = 0.8) -> np.ndarray:
    """Drift a stream's positions sideways (+y) while its velocities say straight ahead."""
    out = rows.copy()
    out[:, 4] += lateral_mps * (out[:, 0] - out[:, 0].min()) / 1000.0
    return out


@pytest.fixture(scope="module")
def trained_start(tmp_path_factory):
    """Fit a GR on clean toy traffic; write a reference set of that traffic (its own run)."""
    from recog_ros.learning.samples import SampleSet
    from recog_ros.learning.train import fit
    folder = tmp_path_factory.mktemp("trained")
    torch.manual_seed(0)
    model = ReCoG(ModelConfig(variant="GR", th=TH, tf=TF))
    clean = SampleSet.from_arrays(build_recording_samples(toy_tracks(frames=300), TH, TF, 2),
                                  ["toy"], [None])
    rng = np.random.default_rng(0)
    for lr, steps in ((3e-3, 600), (1e-3, 300)):
        fit(model, clean, np.resize(np.arange(len(clean)), 64 * steps), clean, lambda *_: None,
            1, 64, lr, rng, progress=False)
    save_checkpoint(folder / "start.pt", model.eval(), {})
    from recog_ros.learning.sanity import straight_road_raster  # a GR reads no map
    reference = SampleSet.from_arrays(build_recording_samples(toy_tracks(frames=200), TH, TF, 3),
                                      ["reference"], [straight_road_raster()])
    reference.save(folder / "reference")
    return folder / "start.pt", folder / "reference"


def test_a_stream_that_drifts_on_purpose_is_refused_by_the_reference_check(
        tmp_path, trained_start):
    """The candidate learns the drift and beats the live model on the drifting newest slice."""
    start, reference = trained_start
    worker = Worker(worker_setup(tmp_path, start, reference=str(reference), lr=1e-3,
                                 rounds={"min_samples": 100, "growth": 0.0, "passes": 100.0,
                                         "max_steps": 300}))
    try:
        worker.inbox.put(protocol.Rows(drifting(recording_rows(toy_tracks(frames=300)))))
        worker.until(lambda w: w.rounds() >= 1)
    finally:
        worker.stop()
    last = worker.statuses[-1]
    figures = last["last_round"]
    assert figures["validation_ade_after_m"] < 0.98 * figures["validation_ade_before_m"]
    assert last["refusals"] == {"reference": 1} and figures["refused"] == "reference", figures
    assert figures["reference_ade_m"] > 1.25 * figures["reference_base_ade_m"]
    assert not worker.accepted and not list((tmp_path / "adapt" / "test" / "models").iterdir())


def test_a_killed_worker_loses_no_stored_sample_and_leaves_no_partial_file(tmp_path):
    """The store is the site's folder: a new worker starts from every sample stored before."""
    import os
    import signal
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    setup = worker_setup(tmp_path, start, rounds={"min_samples": 10**6})  # never a round
    worker = Worker(setup)
    try:
        worker.inbox.put(protocol.Rows(recording_rows(toy_tracks(frames=300))))
        worker.until(lambda w: w.statuses and w.statuses[-1]["samples"] > 0)
        stored = worker.statuses[-1]["samples"]
    finally:
        os.kill(worker.process.pid, signal.SIGKILL)
        worker.process.join(timeout=10)
    store = tmp_path / "adapt" / "test" / "store"
    (store / ".00000099.npz.partial").write_bytes(b"half a part")  # what a kill leaves
    again = Worker(setup)
    try:
        again.until(lambda w: w.statuses)
    finally:
        again.stop()
    assert again.statuses[-1]["samples"] == stored > 50
    assert not list(store.glob(".*.partial"))


def test_a_reset_starts_sampling_again_and_no_sample_spans_two_time_bases(tmp_path):
    """A bag loop: the node says Reset, and the stream's stamps begin again from the start."""
    import threading
    import time as clock
    from recog_ros.learning.live import LiveWorker
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    worker = LiveWorker(queue.Queue(), queue.Queue(),
                        worker_setup(tmp_path, start, rounds={"min_samples": 10**6}))
    receiving = threading.Thread(target=worker.receive, daemon=True)
    receiving.start()
    rows = recording_rows(toy_tracks(frames=300))
    before = rows[rows[:, 0] < rows[:, 0].min() + 12_000] + [100_000, 0, 0, 0, 0, 0, 0, 0]
    try:  # 12 s stamped 100 s on, then the bag loops back to its start
        worker.inbox.put(protocol.Rows(before))
        worker.inbox.put(protocol.Reset())
        worker.inbox.put(protocol.Rows(rows))
        deadline = clock.monotonic() + 30
        while not worker.inbox.empty() and clock.monotonic() < deadline:
            clock.sleep(0.05)
        clock.sleep(0.6)  # the last message handled
        worker.sample()
    finally:
        worker.inbox.put(protocol.Stop())
        receiving.join(timeout=5)
    frames = worker.store.arrays()["frame_id"]
    expected = streamed(rows, len(rows), stride_s=0.2)  # the second stream alone, at once
    assert np.array_equal(np.sort(frames), np.sort(expected["frame_id"]))


def test_validation_samples_share_no_frame_with_the_samples_trained_on():
    store = SampleStore(64 << 20)
    store.add(streamed(recording_rows(toy_tracks(frames=300)), 40))
    train, validation = store.split(TH, TF, None)
    last_trained = (train.frame_id + TF).max()        # the newest frame a trained sample holds
    first_validating = (validation.frame_id - TH + 1).min()
    assert len(train) > 100 and len(validation) > 20 and last_trained < first_validating
