"""The prior of a new site: which sites lend it samples, how it is built, gated and kept."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from recog_ros.learning.live_samples import recording_rows, SampleRecorder, SampleStore
from recog_ros.learning.prior import pooled_samples, read_store, time_split
from recog_ros.learning.sanity import straight_road_raster
from recog_ros.live.disk import enforce_disk_bound, folder_bytes
from recog_ros.live.priors import PRIOR_MIN_STORE_BYTES, prior_sources, Priors
from recog_ros.live.sites import NO_MAP_SITE, SiteFolder
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import toy_tracks
from test_live import TF, TH, Worker, worker_setup
import torch


def stored_site(root: Path, site: str, frames: int = 300, raster=True) -> int:
    """Give ``site`` a sample store of toy traffic (and its raster); how many samples."""
    folder = SiteFolder(root, site).make("test")
    recorder = SampleRecorder(TH, TF, 0.2)
    recorder.add(recording_rows(toy_tracks(frames=frames)))
    samples = recorder.take()
    SampleStore(64 << 20, folder.store_dir).add(samples)
    if raster:
        folder.save_raster(straight_road_raster())
    return int(samples["target_hist"].shape[0])


def padded(root: Path, site: str, raster=True) -> None:
    """Give ``site`` a store big enough to lend (bytes only: for the choice of sources)."""
    folder = SiteFolder(root, site).make("test")
    folder.store_dir.mkdir(parents=True, exist_ok=True)
    (folder.store_dir / "00000001.npz").write_bytes(b"\0" * PRIOR_MIN_STORE_BYTES)
    if raster:
        folder.save_raster(straight_road_raster())


def test_a_prior_is_made_of_the_other_sites_never_the_current_one(tmp_path):
    for site in ("a", "b", "here", NO_MAP_SITE):
        padded(tmp_path, site, raster=site != NO_MAP_SITE)
    padded(tmp_path, "no_raster", raster=False)
    SiteFolder(tmp_path, "few").make("test")  # a site with no samples lends none
    # "here" has samples but no accepted model: it is still never in its own prior
    assert prior_sources(tmp_path, "here", needs_map=True) == ["a", "b"]
    lenders = prior_sources(tmp_path, "here", needs_map=False)
    assert lenders == ["a", "b", NO_MAP_SITE, "no_raster"]
    assert prior_sources(tmp_path, "a", needs_map=True) == ["b", "here"]
    assert prior_sources(tmp_path / "empty", "here", needs_map=True) == []


def test_a_kept_raster_round_trips_and_is_kept_once(tmp_path):
    folder = SiteFolder(tmp_path, "a").make("test")
    raster = straight_road_raster()
    folder.save_raster(raster)
    image, x_min, y_max, resolution = folder.load_raster()
    np.testing.assert_array_equal(image, raster.image)
    assert (x_min, y_max, resolution) == (raster.x_min, raster.y_max, raster.resolution)
    folder.raster_path.write_bytes(b"not a raster")
    folder.save_raster(raster)  # a site is its map: the first one stays
    assert folder.load_raster() is None  # and one that does not read is none, not an error


def test_a_prior_is_found_only_for_exactly_its_sources_and_base(tmp_path):
    priors = Priors(tmp_path)
    for sources in (["a"], ["a", "b"], ["a", "b"], ["b"], ["c"]):
        priors.add(lambda path: path.write_bytes(b"weights"),
                   {"sources": sources, "base": "packaged.pt"})
    assert [p.number for p in priors.kept()] == [3, 4, 5]  # the newest three kept
    assert priors.find(["b", "a"], "packaged.pt").number == 3
    assert priors.find(["a"], "packaged.pt") is None  # removed
    assert priors.find(["b"], "other.pt") is None  # made from another configured model
    assert not list(priors.path.glob(".*.partial"))


def test_pooled_samples_validate_on_each_sites_newest_slice_apart_from_training(tmp_path):
    counts = {site: stored_site(tmp_path, site, frames)
              for site, frames in (("a", 300), ("b", 250))}
    sources = [(site, read_store(SiteFolder(tmp_path, site), 10_000), None) for site in counts]
    train, validation = pooled_samples(sources, TH, TF)
    assert train.scenarios == ["a", "b"] and validation.scenarios == ["a", "b"]
    for k in range(2):
        trained = train.frame_id[train.scenario_index == k]
        held = validation.frame_id[validation.scenario_index == k]
        assert trained.size and held.size and trained.max() + TF < held.min() - TH + 1
    assert len(train) + len(validation) <= sum(counts.values())
    newest = read_store(SiteFolder(tmp_path, "a"), 50)["frame_id"]
    assert newest.size == 50 and newest.min() >= np.sort(sources[0][1]["frame_id"])[-50]
    train_mask, held_mask = time_split(np.arange(100), TH, TF)
    assert not (train_mask & held_mask).any() and held_mask.sum() == 20


def built(key: str):
    """Make a condition: the worker's last status says its prior ``key`` was kept or refused."""
    return lambda w: bool(w.statuses) and w.statuses[-1].get(key, {}).get(
        "refused", "building") != "building"


def untrained_start(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, ReCoG(ModelConfig(variant="GR", th=TH, tf=TF)), {})
    return start


@pytest.mark.parametrize("lr", [3e-3, 0.0])
def test_the_worker_builds_a_prior_from_other_sites_and_uses_it_only_if_it_passes(tmp_path, lr):
    """An untrained start learns the other sites (accepted); at learning rate 0 it is refused."""
    start = untrained_start(tmp_path)
    root = tmp_path / "adapt"
    lent = stored_site(root, "other")
    stored_site(root, "test", frames=200)  # the current site's own: never in its prior
    worker = Worker(worker_setup(tmp_path, start, lr=lr, prior_sources=["other"]))
    try:
        worker.until(built("prior"))
    finally:
        worker.stop()
    prior = worker.statuses[-1]["prior"]
    if lr == 0.0:
        assert prior["refused"] == "validation" and not worker.accepted
        assert not Priors(root).kept()
        return
    assert prior["refused"] is None, prior
    accepted, = worker.accepted
    summary = accepted.summary
    assert summary["kind"] == "prior" and summary["sources"] == summary["used"] == ["other"]
    assert summary["train_samples"] + summary["validation_samples"] <= lent
    assert summary["validation_ade_after_m"] < 0.98 * summary["validation_ade_before_m"]
    kept, = Priors(root).kept()
    assert Path(accepted.path) == kept.path and kept.summary["sources"] == ["other"]
    assert not SiteFolder(root, "test").models()  # a prior is not the site's own model


def test_a_site_builds_the_next_sites_prior_ahead_and_a_new_site_finds_it_ready(tmp_path):
    """Built beside the site's rounds from the sites learnt so far, this one included; kept."""
    from recog_ros.live import protocol
    start = untrained_start(tmp_path)
    root = tmp_path / "adapt"
    stored_site(root, "other", frames=1300)  # enough to lend (PRIOR_MIN_STORE_BYTES)
    worker = Worker(worker_setup(tmp_path, start, next_site_prior_samples=50))
    try:
        worker.inbox.put(protocol.Rows(recording_rows(toy_tracks(frames=1300))))
        worker.until(built("next_site_prior"))
    finally:
        worker.stop()
    ahead = worker.statuses[-1]["next_site_prior"]
    assert ahead["refused"] is None and ahead["sources"] == ["other", "test"], ahead
    # the site's own rounds went on (and go live); the next site's prior does not go live here
    assert worker.rounds() >= 1
    assert all(a.summary.get("kind") != "prior" for a in worker.accepted)
    kept, = Priors(root).kept()
    assert kept.summary["built_at"] == "test" and kept.path == Path(ahead["path"])
    # a new site finds it ready; the site it was built at never starts from it
    assert Priors(root).find(prior_sources(root, "new", needs_map=False), str(start)) == kept
    assert Priors(root).find(prior_sources(root, "test", needs_map=False), str(start)) is None


def test_the_disk_bound_removes_what_matters_least_and_never_the_current_site(tmp_path):
    for site in ("old", "recent", "here"):
        folder = SiteFolder(tmp_path, site).make("test")
        folder.store_dir.mkdir(parents=True, exist_ok=True)
        for part in range(1, 4):
            (folder.store_dir / f"{part:08d}.npz").write_bytes(b"\0" * 1000)
        model = folder.add_model(lambda path: path.write_bytes(b"\0" * 1000), {})
        folder.add_model(lambda path: path.write_bytes(b"\0" * 1000), {})
        folder.roll_back(model.path.with_name("0002.pt"))
    for when, site in enumerate(("old", "recent", "here")):
        for path in (SiteFolder(tmp_path, site).path, SiteFolder(tmp_path, site).store_dir,
                     SiteFolder(tmp_path, site).models_dir):
            os.utime(path, (1000 + when, 1000 + when))
    total = folder_bytes(tmp_path)
    assert enforce_disk_bound(tmp_path, total, "here") == []
    removed = enforce_disk_bound(tmp_path, total - 4500, "here")
    # the rolled-back models first, then the least recently used site's oldest samples
    assert sorted(removed[:6]) == [f"{site}/models/0002.rolled_back.{suffix}"
                                   for site in ("here", "old", "recent")
                                   for suffix in ("json", "pt")]
    assert removed[6] == "old/store/00000001.npz" and folder_bytes(tmp_path) <= total - 4500
    removed = enforce_disk_bound(tmp_path, 3000, "here")
    here = SiteFolder(tmp_path, "here")
    assert len(here.store_parts()) == 3 and [m.number for m in here.models()] == [1]
    assert "old" in removed and not SiteFolder(tmp_path, "old").path.exists()


def test_recog_adapt_builds_the_prior_from_two_adaptation_dirs_and_a_root(
        tmp_path, toy_root, capsys):
    import json
    from recog_ros.tools.cli import main
    start = untrained_start(tmp_path)
    for node in ("car_a", "car_b"):
        stored_site(tmp_path / node, "site_of_" + node, frames=250)
    args = ["adapt", "--prior-from", str(tmp_path / "car_a"), str(tmp_path / "car_b"),
            "--root", str(toy_root), "--init", str(start), "--lr", "3e-3"]
    assert main(args + ["--out", str(tmp_path / "prior.pt")]) == 0
    report = json.loads(capsys.readouterr().out.split("\nprior of")[0])
    assert report["sources"][:2] == [f"{tmp_path / 'car_a'}:site_of_car_a",
                                     f"{tmp_path / 'car_b'}:site_of_car_b"]
    assert report["sources"][2].startswith("toy_road:") and report["refused"] is None
    assert report["validation_ade_after_m"] < report["validation_ade_before_m"]
    assert (tmp_path / "prior.pt").is_file()
    # learning rate 0: no better than the start, refused, nothing written, a non-zero exit
    assert main(args[:-1] + ["0", "--out", str(tmp_path / "refused.pt")]) == 1
    assert "refused by the gate (validation)" in capsys.readouterr().err
    assert not (tmp_path / "refused.pt").exists()


def test_recog_adapt_builds_the_prior_under_torchrun(tmp_path):
    """Two ranks (DDP), rank 0 writes and reports: many sites train as `recog train` does."""
    import json
    import subprocess
    import sys
    start = untrained_start(tmp_path)
    for site in ("a", "b"):
        stored_site(tmp_path / "adapt", site, frames=250)
    torchrun = Path(sys.executable).parent / "torchrun"
    result = subprocess.run(
        [str(torchrun), "--nproc_per_node", "2", "-m", "recog_ros.tools.cli", "adapt",
         "--prior-from", str(tmp_path / "adapt"), "--init", str(start), "--lr", "3e-3",
         "--out", str(tmp_path / "prior.pt")], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    report = json.loads(result.stdout.split("\nprior of")[0])  # one report: rank 0's
    assert result.stdout.count("prior of 2 sources") == 1
    assert report["world_size"] == 2 and report["refused"] is None
    assert report["validation_ade_after_m"] < report["validation_ade_before_m"]
    _, payload = load_checkpoint(tmp_path / "prior.pt")
    assert payload["data_summary"]["prior"]["world_size"] == 2


def test_the_sites_own_samples_are_stored_while_its_prior_builds_and_at_a_stop(
        tmp_path, monkeypatch):
    """A prior that outlasts the replay loses none of the site's samples (a busy host)."""
    import queue
    import threading
    import time
    from recog_ros.live import protocol
    from recog_ros.learning import live, live_priors
    for module in (live, live_priors):  # the worker's loop and the one beside a prior
        monkeypatch.setattr(module, "SAMPLE_EVERY_S", 0.1)
    start = untrained_start(tmp_path)
    worker = live.LiveWorker(queue.Queue(), queue.Queue(), worker_setup(
        tmp_path, start, rounds={"min_samples": 10**6}, prior_sources=["other"]))
    seen_while_building = []

    def slow_prior(names, next_site=False) -> bool:  # stands for minutes of an idle core
        worker.status["state"] = "building a prior from 1 sites"
        deadline = time.monotonic() + 30
        while not len(worker.store) and time.monotonic() < deadline:
            time.sleep(0.05)
        seen_while_building.append((len(worker.store), worker.status["state"]))
        return False

    monkeypatch.setattr(worker, "build_prior", slow_prior)
    rows = recording_rows(toy_tracks(frames=300))
    early = rows[:, 0] < np.median(rows[:, 0])
    first, last = rows[early], rows[~early]
    worker.inbox.put(protocol.Rows(first))
    running = threading.Thread(target=worker.run, daemon=True)
    running.start()
    deadline = time.monotonic() + 30
    while not seen_while_building and time.monotonic() < deadline:
        time.sleep(0.05)
    stored, state = seen_while_building[0]
    assert stored > 0 and state.startswith("building a prior")
    worker.inbox.put(protocol.Rows(last))  # then the node stops at once
    worker.inbox.put(protocol.Stop())
    running.join(timeout=30)
    assert not running.is_alive()
    recorder = SampleRecorder(TH, TF, 0.2)
    recorder.add(rows)
    expected = recorder.take()["frame_id"]
    assert np.array_equal(np.sort(worker.store.arrays()["frame_id"]), np.sort(expected))


def test_a_half_written_prior_left_by_a_dead_worker_is_removed_and_a_fresh_one_kept(tmp_path):
    priors = Priors(tmp_path)
    priors.path.mkdir(parents=True)
    dead, writing = priors.path / ".0001.pt.partial", priors.path / ".0002.pt.partial"
    for partial in (dead, writing):
        partial.write_bytes(b"half a checkpoint")
    os.utime(dead, (0, 0))  # written long ago: its writer is gone
    assert priors.remove_stale_partials() == [dead.name]
    assert not dead.exists() and writing.exists()  # another node may be writing it now
