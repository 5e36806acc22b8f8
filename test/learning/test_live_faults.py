"""
A tracker's faults in the stream the worker learns from: refused, counted, and harmless.

A quarter of the tracks of a bundled SUMO bag are corrupted as a faulty tracker would (two ids
swapped mid-track, a track jumping 3 m for a frame, headings flipped), and the adaptation
worker's own steps (``learning.live.LiveWorker``, run in this process) learn from the stream. The
refused samples are counted by reason, and the model it ends with is no worse on clean held-out
traffic than the model adapted from the same stream without the faults, within the spread of two
clean runs of other seeds.
"""
from __future__ import annotations

from pathlib import Path
import queue

import numpy as np
import pytest
from recog_ros.accel.predict import most_likely_ade
from recog_ros.data.bag import read_bag
from recog_ros.learning.live import LiveWorker
from recog_ros.learning.live_samples import recording_rows
from recog_ros.learning.samples import build_recording_samples, SampleSet
from recog_ros.learning.sanity import straight_road_raster
from recog_ros.model.checkpoint import save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
import torch

BAG = Path(__file__).parents[2] / "bags" / "sumo_roundabout_s100"
TH, TF = 10, 10
STREAM_S, HELD_OUT_S = 60.0, 25.0  # learnt from the first minute, scored on the last 25 s


def corrupt(rows: np.ndarray, share: float, rng) -> np.ndarray:
    """Corrupt ``share`` of the tracks: id swaps, one-frame 3 m jumps, flipped headings."""
    out = rows.copy()
    tracks = rng.permutation(np.unique(out[:, 1]))[:int(share * np.unique(out[:, 1]).size)]
    for k, track in enumerate(tracks):
        mine = np.flatnonzero(out[:, 1] == track)
        stamps = np.unique(out[mine, 0])
        if k % 3 == 0 and k + 1 < len(tracks):  # swap ids with the next chosen track, half-way
            other = tracks[k + 1]
            late = out[:, 0] >= stamps[len(stamps) // 2]
            a, b = late & (out[:, 1] == track), late & (out[:, 1] == other)
            out[a, 1], out[b, 1] = other, track
        elif k % 3 == 1:  # jumps 3 m for single frames
            for stamp in rng.choice(stamps, size=min(4, stamps.size), replace=False):
                out[mine[out[mine, 0] == stamp], 3] += 3.0
        else:  # the heading flips now and then
            for stamp in rng.choice(stamps, size=min(8, stamps.size), replace=False):
                out[mine[out[mine, 0] == stamp], 7] += np.pi
    return out


def adapt(rows: np.ndarray, start: Path, folder: Path, seed: int) -> LiveWorker:
    """Run the worker's own steps on ``rows`` as they would arrive: sample, then rounds."""
    setup = {"live": str(start), "adaptation_dir": str(folder), "site": f"seed{seed}",
             "cap_bytes": 256 << 20, "margin": 0.0, "stride_s": 0.2, "lr": 3e-3, "seed": seed,
             "rounds": {"min_samples": 200, "growth": 0.5, "passes": 2.0}}
    torch.manual_seed(seed)
    worker = LiveWorker(queue.Queue(), queue.Queue(), setup)
    chunk = 2000
    for begin in range(0, len(rows), chunk):
        worker.recorder.add(rows[begin:begin + chunk])
        if worker.sample():
            worker.train_round()
    return worker


@pytest.mark.slow
def test_corrupted_tracks_are_refused_and_do_not_make_the_adapted_model_worse(tmp_path):
    tracks, _ = read_bag(BAG)
    first = tracks.timestamp_ms.min()
    stream = tracks.select(tracks.timestamp_ms < first + STREAM_S * 1000)
    held = tracks.select(tracks.timestamp_ms >= tracks.timestamp_ms.max() - HELD_OUT_S * 1000)
    clean_held = SampleSet.from_arrays(build_recording_samples(held, TH, TF, 5), ["held out"],
                                       [straight_road_raster()])
    start = tmp_path / "start.pt"
    torch.manual_seed(0)
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    rows = recording_rows(stream)
    clean = [adapt(rows, start, tmp_path / "adapt", seed) for seed in (1, 2)]
    faulty = adapt(corrupt(rows, 0.25, np.random.default_rng(0)), start, tmp_path / "adapt", 1)
    refused = dict(faulty.refused)
    assert refused.get("jump", 0) > 0 and refused.get("yaw_rate", 0) > 0, refused
    assert not any(worker.refused for worker in clean)  # the clean stream is clean
    assert all(worker.status["accepted"] > 0 for worker in clean + [faulty])
    ade = [most_likely_ade(worker.live.eval(), clean_held) for worker in clean + [faulty]]
    noise = abs(ade[0] - ade[1])
    assert ade[2] <= max(ade[0], ade[1]) + max(noise, 0.02), (ade, refused)
