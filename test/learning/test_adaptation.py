"""``recog train --init`` and ``recog adapt``: fine-tuning on a site's own recordings."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.data.interaction import write_lanelet_map, write_track_csv
from recog_ros.learning.adaptation import (adapt, bag_recordings, root_recordings, site_samples,
                                           time_slices)
from recog_ros.learning.samples import build_recording_samples, build_samples
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from recog_ros.tools.cli import main as recog
from scenes import toy_map, toy_tracks
import torch

TH, TF = 10, 10


@pytest.fixture
def site_root(tmp_path):
    """Write the toy road with 30 s of traffic: long enough for three parts of 2 s windows."""
    root = tmp_path / "site"
    write_lanelet_map(toy_map(), root / "maps" / "toy_road.osm")
    write_track_csv(toy_tracks(frames=300),
                    root / "recorded_trackfiles" / "toy_road" / "vehicle_tracks_000.csv")
    return root


@pytest.fixture
def small_checkpoint(tmp_path):
    """Save an untrained GH of Th = Tf = 10 frames: the toy scene holds samples of that length."""
    torch.manual_seed(0)
    path = tmp_path / "small.pt"
    save_checkpoint(path, ReCoG(ModelConfig(variant="GH", th=TH, tf=TF)),
                    {"map_dropout": 0.1, "neighbour_dropout": 0.1, "standing_share": 0.0})
    return path


def test_time_slices_keep_the_parts_apart_and_hold_out_the_end():
    frames = np.arange(9, 300 - 10)
    parts = time_slices(frames, 0, 299, TH, TF, held_out=0.2, validation=0.1)
    covered = {name: set() for name in parts}
    for name, mask in parts.items():
        assert mask.any()
        for t in frames[mask]:
            covered[name] |= set(range(t - TH + 1, t + TF + 1))
    assert not covered["train"] & covered["validation"]
    assert not covered["validation"] & covered["held_out"]
    assert max(covered["train"]) < min(covered["validation"]) < min(covered["held_out"])
    assert min(covered["held_out"]) >= 240  # the last fifth


def test_site_samples_are_the_dataset_samples_of_each_part(site_root):
    recordings = root_recordings(site_root)
    parts = site_samples(recordings, TH, TF, stride_s=0.1)
    tracks = recordings[0].tracks
    every = build_recording_samples(tracks, TH, TF, stride_frames=1)
    pairs = zip(every["track_id"], every["frame_id"])
    key = {(int(t), int(f)): i for i, (t, f) in enumerate(pairs)}
    seen = set()
    for samples in parts.values():
        for i, (track, frame) in enumerate(zip(samples.track_id, samples.frame_id)):
            j = key[(int(track), int(frame))]
            for name in ("target_hist", "future"):  # the cache keeps float32
                np.testing.assert_array_equal(getattr(samples, name)[i],
                                              every[name][j].astype(np.float32))
            assert (track, frame) not in seen
            seen.add((track, frame))
        hist, _, counts = samples.neighbours_of(np.arange(len(samples)))
        assert counts.sum() == hist.shape[0]
    assert max(parts["train"].frame_id) < min(parts["held_out"].frame_id)


def test_adapt_writes_a_site_model_that_beats_its_start_on_validation(
        site_root, small_checkpoint, tmp_path):
    out = tmp_path / "site.pt"
    report = adapt(root_recordings(site_root), out, small_checkpoint, epochs=3, lr=3e-3,
                   stride_s=0.1, progress=False)
    assert report["samples"]["train"] > report["samples"]["held_out"] > 0
    assert report["validation_ade_after_m"] < report["validation_ade_before_m"]
    assert report["chosen_epoch"] >= 1
    # the paper's schedule from the given rate: halved after epochs 1 and 2
    assert [entry["lr"] for entry in report["history"]] == pytest.approx([3e-3, 1.5e-3, 7.5e-4])
    model, payload = load_checkpoint(out)
    assert (model.config.th, model.config.tf, model.config.variant) == (TH, TF, "GH")
    summary = payload["data_summary"]
    assert summary["site"] == ["toy_road"] and summary["init"] == str(small_checkpoint)
    assert payload["metrics"]["held_out_ade_after_m"] == pytest.approx(
        report["held_out_ade_after_m"])


def test_a_fine_tuning_that_does_not_beat_its_start_keeps_the_start(
        site_root, small_checkpoint, tmp_path):
    report = adapt(root_recordings(site_root), tmp_path / "site.pt", small_checkpoint, epochs=1,
                   lr=50.0, stride_s=0.1, progress=False)  # a step that ruins it
    assert report["chosen_epoch"] == 0
    start, _ = load_checkpoint(small_checkpoint)
    kept, _ = load_checkpoint(tmp_path / "site.pt")
    for name, value in start.state_dict().items():
        assert torch.equal(kept.state_dict()[name], value), name


@pytest.mark.parametrize("modes_better", [True, False])
def test_a_k_mode_fine_tuning_keeps_its_best_epoch_only_if_its_modes_are_better_too(
        site_root, tmp_path, monkeypatch, modes_better):
    """The live worker's rule: a most likely mode bought with worse modes is not kept."""
    from recog_ros.learning import adaptation
    torch.manual_seed(0)
    start_path = tmp_path / "k3.pt"
    save_checkpoint(start_path, ReCoG(ModelConfig(variant="GH", th=TH, tf=TF, modes=3)), {})
    scored, real = [], adaptation.validation_scores

    def scores(model, samples):  # validation and held out: the start's, then the kept epoch's
        scored.append(model.config.modes)
        worse = 1.0 if not scored[2:] else 0.8 if modes_better else 1.2
        return {**real(model, samples), "brier_min_fde": worse}

    monkeypatch.setattr(adaptation, "validation_scores", scores)
    report = adapt(root_recordings(site_root), tmp_path / "site.pt", start_path, epochs=3,
                   lr=3e-3, stride_s=0.1, progress=False)
    assert scored == [3, 3, 3, 3]
    assert report["validation_brier_min_fde_after_m"] == (0.8 if modes_better else 1.0)
    assert (report["chosen_epoch"] >= 1) == modes_better
    # the held-out calibration error, before and after: the same model when the start is kept
    assert 0.0 <= report["held_out_ece_before"] <= 1.0
    assert (report["held_out_ece_after"] == report["held_out_ece_before"]) != modes_better
    start, _ = load_checkpoint(start_path)
    kept, _ = load_checkpoint(tmp_path / "site.pt")
    same = all(torch.equal(kept.state_dict()[name], value)
               for name, value in start.state_dict().items())
    assert same != modes_better
    # a kept epoch has its temperature fitted again on the validation slice, kept if it helps
    fit = report.get("calibration")
    assert (fit is not None) == modes_better
    if fit is not None:
        assert fit["temperature_before"] == start.config.mode_temperature
        assert fit["ece_after"] <= fit["ece_before"]
        assert kept.config.mode_temperature == (fit["temperature"] if fit["kept"]
                                                else start.config.mode_temperature)


def test_adapt_from_a_bag(site_root, small_checkpoint, tmp_path, capsys):
    bag = tmp_path / "bag"
    assert recog(["bag", "--root", str(site_root), "--scenario", "toy_road", "--file", "0",
                  "--out", str(bag)]) == 0
    capsys.readouterr()
    assert recordings_equal(bag_recordings(bag)[0].tracks, root_recordings(site_root)[0].tracks)
    out = tmp_path / "site.pt"
    assert recog(["adapt", "--bag", str(bag), "--init", str(small_checkpoint), "--epochs", "1",
                  "--stride", "0.1", "--out", str(out)]) == 0
    assert "held-out ADE: constant velocity" in capsys.readouterr().out
    load_checkpoint(out)


def recordings_equal(a, b) -> bool:
    return bool(np.array_equal(a.frame_id, b.frame_id) and np.allclose(a.x, b.x, atol=1e-6))


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("recog ") and "Traceback" not in err[0], err
    return err[0]


def test_adapt_bad_inputs_give_one_line_and_write_nothing(toy_root, site_root, small_checkpoint,
                                                          tmp_path, capsys):
    out = tmp_path / "site.pt"
    # the packaged model needs 8 s windows: the toy scene's 8 s cannot be cut into three parts
    assert recog(["adapt", "--root", str(toy_root), "--out", str(out)]) == 2
    assert "no sample with 30 history and 50 future frames" in one_error_line(capsys)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert recog(["adapt", "--root", str(site_root), "--init", str(small_checkpoint),
                  "--out", str(blocker / "site.pt")]) == 2
    assert "cannot write there" in one_error_line(capsys)
    assert recog(["adapt", "--root", str(site_root), "--scenario", "elsewhere",
                  "--init", str(small_checkpoint), "--out", str(out)]) == 2
    assert "unknown scenario" in one_error_line(capsys)
    assert recog(["adapt", "--out", str(out)]) == 2
    assert "--bag BAG or with --root" in one_error_line(capsys)
    assert recog(["adapt", "--bag", str(tmp_path / "none"), "--out", str(out)]) == 2
    one_error_line(capsys)
    assert not out.exists() and not list(tmp_path.glob(".site.pt*"))


def test_train_init_fine_tunes_and_refuses_another_horizon(toy_root, small_checkpoint, tmp_path,
                                                           capsys):
    cache = tmp_path / "cache"
    build_samples(toy_root, None, th=TH, tf=TF, stride_s=0.5, progress=False).save(cache)
    out = tmp_path / "tuned.pt"
    assert recog(["train", "--data", str(cache), "--val", str(cache), "--init",
                  str(small_checkpoint), "--epochs", "1", "--out", str(out)]) == 0
    model, payload = load_checkpoint(out)
    assert model.config.th == TH and payload["data_summary"]["init"] == str(small_checkpoint)
    capsys.readouterr()
    assert recog(["train", "--data", str(cache), "--init", str(small_checkpoint),
                  "--variant", "GR", "--out", str(tmp_path / "x.pt")]) == 2
    assert "come from the checkpoint; drop --variant" in one_error_line(capsys)
    other = tmp_path / "other"
    build_samples(toy_root, None, th=TH, tf=5, stride_s=0.5, progress=False).save(other)
    assert recog(["train", "--data", str(other), "--init", str(small_checkpoint),
                  "--out", str(tmp_path / "x.pt")]) == 2
    assert "samples have Th=10, Tf=5; the model reads Th=10" in one_error_line(capsys)
    assert not (tmp_path / "x.pt").exists()
