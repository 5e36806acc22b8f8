"""Live adaptation through the node's real callbacks: samples, resume, a dead worker, the swap."""
from __future__ import annotations

import json
import os
import queue
import signal
import threading
import time

from msg_adapters import ObjectState, state_to_odometry
from node_harness import BASE, frame, send, set_clock, status
import numpy as np
import rclpy
from recog_ros.learning.live_samples import SampleRecorder
from recog_ros.learning.samples import build_recording_samples
from recog_ros.learning.sanity import straight_road_raster
from recog_ros.live.priors import PRIOR_MIN_STORE_BYTES, Priors
from recog_ros.live.sites import NO_MAP_SITE, SiteFolder
from recog_ros.model.checkpoint import load_checkpoint, save_checkpoint
from recog_ros.model.network import ModelConfig, ReCoG
from scenes import toy_tracks
import torch

CARS = ["car/1", "car/2", "car/3"]


def wait_for(condition, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def test_the_node_records_the_samples_the_dataset_builds(make_node):
    """A recording sent as Odometry, judged by the node: the same samples as `recog dataset`."""
    from recog_ros.live.node_side import drain
    node = make_node()
    recorded = queue.SimpleQueue()
    node.core.record_observations(recorded)
    tracks = toy_tracks(frames=200)
    for f in np.unique(tracks.frame_id):
        rows = np.flatnonzero(tracks.frame_id == f)
        stamp = int(tracks.timestamp_ms[rows[0]]) * 1_000_000 + BASE
        set_clock(node, stamp)
        for row in rows:
            label = tracks.label(row)
            send(node, state_to_odometry(ObjectState(
                label, label.rpartition("/")[0], stamp, float(tracks.x[row]),
                float(tracks.y[row]), float(tracks.vx[row]), float(tracks.vy[row]),
                float(tracks.headings[row]))))
        node.step()
    recorder = SampleRecorder(10, 10, stride_s=0.5)
    recorder.add(node.adaptation.rows(drain(recorded)))
    live = recorder.take()
    offline = build_recording_samples(tracks, 10, 10, stride_frames=5)
    seen = np.flatnonzero(offline["frame_id"] + 10 < tracks.frame_id.max())  # last one: open
    order_live = np.lexsort((live["pose"][:, 0], live["frame_id"]))
    order_offline = seen[np.lexsort((offline["pose"][seen, 0], offline["frame_id"][seen]))]
    assert live["frame_id"].size == seen.size > 50
    np.testing.assert_array_equal(live["frame_id"][order_live] - BASE // 100_000_000,
                                  offline["frame_id"][order_offline])
    for key in ("target_hist", "future"):
        np.testing.assert_allclose(live[key][order_live], offline[key][order_offline], atol=1e-6)


def site_model(root, site=NO_MAP_SITE, th=10, tf=10, seed=1):
    """Keep a model as the worker keeps an accepted one, in ``site``'s folder under ``root``."""
    torch.manual_seed(seed)
    model = ReCoG(ModelConfig(th=th, tf=tf))
    return SiteFolder(root, site).add_model(lambda path: save_checkpoint(path, model, {}),
                                            {"site": site}).path


def test_a_restarted_node_starts_from_the_site_model_it_accepted(make_node, tmp_path):
    path = site_model(tmp_path / "adapt")
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")
    assert node.adaptation.setup["live"] == str(path)
    _, _, values = status(node)
    assert values["adaptation"] == "on" and values["adaptation_live_model"] == str(path)
    assert values["adaptation_last_live_ece"] == ""  # no round yet
    expected, _ = load_checkpoint(path)
    runner = node.models.main
    assert torch.equal(runner.model.state_dict()["embed.weight"],
                       expected.state_dict()["embed.weight"])


def lending(root, site):
    """Give ``site`` samples enough to lend to a prior (bytes only) and its raster."""
    folder = SiteFolder(root, site).make("test")
    folder.store_dir.mkdir(parents=True, exist_ok=True)
    (folder.store_dir / "00000001.npz").write_bytes(b"\0" * PRIOR_MIN_STORE_BYTES)
    folder.save_raster(straight_road_raster())


def kept_prior(root, sources, base, seed=2):
    """Keep a prior as the worker keeps one that passed its gates."""
    torch.manual_seed(seed)
    model = ReCoG(ModelConfig(th=10, tf=10))
    return Priors(root).add(lambda path: save_checkpoint(path, model, {}),
                            {"kind": "prior", "sources": sources, "base": str(base)}).path


def test_a_new_site_with_no_other_sites_starts_from_the_configured_model(
        make_node, tmp_path, checkpoint):
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")
    assert node.adaptation.setup["live"] == str(checkpoint) == node.adaptation.setup["base"]
    assert node.adaptation.setup["prior_sources"] == [] and node.adaptation.prior is None
    assert status(node)[2]["adaptation_prior_sources"] == ""


def test_a_new_site_builds_its_prior_from_the_other_sites_not_from_its_own_samples(
        make_node, tmp_path, checkpoint):
    root = tmp_path / "adapt"
    lending(root, "other")
    lending(root, NO_MAP_SITE)  # the node's own site: samples, no accepted model yet
    node = make_node("adaptation:=true", f"adaptation_dir:={root}")
    assert node.adaptation.site == NO_MAP_SITE
    assert node.adaptation.setup["prior_sources"] == ["other"]
    assert node.adaptation.setup["live"] == str(checkpoint)  # until the prior passes its gates


def test_a_new_site_starts_from_the_kept_prior_of_exactly_the_other_sites(
        make_node, tmp_path, checkpoint):
    root = tmp_path / "adapt"
    lending(root, "other")
    prior = kept_prior(root, ["other"], checkpoint)
    node = make_node("adaptation:=true", f"adaptation_dir:={root}")
    assert node.adaptation.setup["live"] == str(prior)
    assert node.adaptation.setup["prior_sources"] == []  # nothing to build
    assert status(node)[2]["adaptation_prior_sources"] == "other"
    expected, _ = load_checkpoint(prior)
    assert torch.equal(node.models.main.model.state_dict()["embed.weight"],
                       expected.state_dict()["embed.weight"])


def test_a_restart_at_a_learnt_site_resumes_its_own_model_not_the_prior(
        make_node, tmp_path, checkpoint):
    root = tmp_path / "adapt"
    lending(root, "other")
    kept_prior(root, ["other"], checkpoint)
    own = site_model(root)
    node = make_node("adaptation:=true", f"adaptation_dir:={root}")
    assert node.adaptation.setup["live"] == str(own) and node.adaptation.prior is None
    assert status(node)[2]["adaptation_prior_sources"] == ""


def test_a_site_model_of_another_horizon_is_named_and_left(make_node, tmp_path):
    path = site_model(tmp_path / "adapt", th=20)
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")
    assert node.adaptation.setup["live"] != str(path) and path.is_file()
    assert node.core.config.th == 10


def test_a_site_model_of_another_mode_count_is_not_resumed(tmp_path):
    from recog_ros.live.resume import resume_problem
    configured = tmp_path / "k1.pt"
    save_checkpoint(configured, ReCoG(ModelConfig(th=10, tf=10)), {})
    adapted = tmp_path / "site.pt"
    save_checkpoint(adapted, ReCoG(ModelConfig(th=10, tf=10, modes=3)), {})
    model, why = resume_problem(adapted, str(configured))
    assert model is None and "K=3, the checkpoint GH Th=10 Tf=10 K=1" in why


def test_killing_the_worker_leaves_the_node_predicting_and_says_so(make_node, tmp_path):
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")
    wait_for(lambda: node.adaptation.process is not None and node.adaptation.process.is_alive())
    os.kill(node.adaptation.process.pid, signal.SIGKILL)
    wait_for(lambda: node.adaptation.deaths == 1)
    level, message, values = status(node)
    assert "adaptation worker died" in message and values["adaptation_worker"] == "down"
    for k in range(30):
        frame(node, k, CARS)
        node.step()
    assert node.published["predictions"][-1].joint_names == CARS


def test_no_tick_waits_on_a_swap(make_node, tmp_path, monkeypatch):
    node = make_node()
    path = site_model(tmp_path / "adapt")
    release, preparing = threading.Event(), threading.Event()
    prepare = node.models.prepare

    def slow_prepare(model, role="main"):
        preparing.set()
        release.wait(30)
        return prepare(model, role)

    monkeypatch.setattr(node.models, "prepare", slow_prepare)
    old = node.models.main
    summary = {"validation_ade_before_m": 1.0, "validation_ade_after_m": 0.9,
               "validation_samples": 10}
    swapping = threading.Thread(target=node.adaptation._swap_in, args=(str(path), summary))
    swapping.start()
    preparing.wait(30)
    for k in range(30):  # the ticks go on on the old model while the new one is prepared
        frame(node, k, CARS)
        node.step()
    assert node.published["predictions"][-1].joint_names == CARS
    assert node.models.main is old
    release.set()
    swapping.join(30)
    assert node.models.main is not old and node.adaptation.swaps == 1
    for k in range(30, 33):  # the ticks after the swap predict with the site model
        frame(node, k, CARS)
        node.step()
    last = node.published["predictions"][-1]
    assert last.joint_names == CARS
    published = np.array([[[p.transforms[i].translation.x, p.transforms[i].translation.y]
                           for p in last.points] for i in range(len(CARS))])
    np.testing.assert_allclose(published, own_prediction(path, 33), atol=1e-4)


def own_prediction(checkpoint, frames: int) -> np.ndarray:
    """Predict ``frames`` cycles of ``CARS`` (``node_harness.frame``) with the model alone."""
    from recog_ros.predictor.core import Predictor
    from node_harness import S as SECOND, STEP as TICK
    core = Predictor(load_checkpoint(checkpoint)[0], None, min_history_steps=5)
    result = None
    for k in range(frames):
        stamp = BASE + k * TICK
        for i, label in enumerate(CARS):
            core.observe(label, "car", stamp, 10.0 * (stamp - BASE) / SECOND, 4.0 * i, 10.0,
                         0.0, 0.0, stamp)
        while (newer := core.tick()) is not None:
            result = newer
    return result.paths


def test_turning_adaptation_off_stops_the_worker_and_keeps_the_live_model(make_node, tmp_path):
    from rclpy.parameter import Parameter
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")
    wait_for(lambda: node.adaptation.process is not None and node.adaptation.process.is_alive())
    process, runner = node.adaptation.process, node.models.main
    node.set_parameters([Parameter("adaptation", value=False)])
    assert not process.is_alive() and node.adaptation.process is None
    assert node.models.main is runner and node.core._observations is None
    assert status(node)[2]["adaptation"] == "off"


def test_an_unwritable_adaptation_dir_leaves_a_frozen_node_that_serves(make_node, tmp_path):
    from rclpy.parameter import Parameter
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    node = make_node("adaptation:=true", f"adaptation_dir:={blocker / 'site'}")
    assert not node.adaptation.running and node.adaptation.process is None
    _, _, values = status(node)
    assert values["adaptation"] == "frozen"
    assert values["adaptation_learning"].startswith("no: adaptation_dir")
    assert "cannot write there" in values["adaptation_learning"]
    for k in range(30):
        frame(node, k, CARS)
        node.step()
    assert node.published["predictions"][-1].joint_names == CARS
    # asked for at run time, the same folder is refused in one line
    result, = node.set_parameters([Parameter("adaptation", value=True)])
    assert not result.successful and "cannot write there" in result.reason
    assert "\n" not in result.reason and not node.adaptation.running


def test_learning_is_on_when_no_parameter_is_given(make_node, ros_home_of_the_suite):
    node = make_node(frozen=False)
    assert node.settings.adaptation and node.adaptation.running
    assert node.adaptation.root == ros_home_of_the_suite / "recog_ros" / "adaptation"
    assert status(node)[2]["adaptation"] == "on"


def test_diagnostics_say_whether_the_site_learns_and_why_not(make_node, tmp_path, monkeypatch):
    from recog_ros.live.node_side import LiveAdaptation
    from recog_ros.live.report import NOT_LEARNING_AFTER
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}",
                     "adaptation_min_samples:=300")
    adaptation = node.adaptation
    adaptation.stop()
    assert adaptation.learning() == "no: adaptation is off"
    # the worker's statuses, as they come (stopped: no real one overwrites them)
    monkeypatch.setattr(LiveAdaptation, "running", property(lambda self: True))
    adaptation.process = object()
    adaptation.worker_status = {"state": "collecting", "samples": 120, "rounds": 0}
    assert adaptation.learning() == "yes: collecting, 120 of 300 samples for the first round"
    adaptation.worker_status = {"state": "collecting", "samples": 900, "rounds": 4,
                                "refused_in_a_row": NOT_LEARNING_AFTER,
                                "last_round": {"refused": "reference"}}
    line = status(node)[2]["adaptation_learning"]
    assert line.startswith(f"no: the last {NOT_LEARNING_AFTER} candidates were refused "
                           "(reference)") and "the live model stays" in line
    adaptation.worker_status["refused_in_a_row"] = 0  # a round accepted: learning again
    assert adaptation.learning() == "yes: collecting"
    # the prior this site builds for the next new one
    assert status(node)[2]["adaptation_next_site_prior"] == ""
    adaptation.worker_status["next_site_prior"] = {"sources": ["a", "b"], "refused": "building"}
    assert status(node)[2]["adaptation_next_site_prior"] == "building from 2 sites"
    adaptation.worker_status["next_site_prior"].update(refused=None, path="priors/0004.pt")
    assert status(node)[2]["adaptation_next_site_prior"] == "kept from 2 sites: priors/0004.pt"
    adaptation.process = None
    assert adaptation.learning() == "no: the worker is down, restarting"


def test_a_failure_in_the_adaptation_thread_is_caught_counted_and_survived(
        make_node, tmp_path, monkeypatch):
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'adapt'}")

    def broken(observations):
        raise ValueError("an injected fault")

    monkeypatch.setattr(node.adaptation, "rows", broken)
    for k in range(5):
        frame(node, k, CARS)
        node.step()
    wait_for(lambda: node.health.failures.get("adaptation", 0) >= 1)
    assert node.adaptation.running
    level, message, values = status(node)
    assert values["adaptation_thread_failures"] >= 1 and "adaptation thread failed" in message


class _Alive:
    pid = 0

    def is_alive(self) -> bool:
        return True


class _Inbox(list):
    def put(self, item) -> None:
        self.append(item)


def test_a_history_reset_restarts_the_workers_sampling(make_node):
    """After a bag loop the rows of the last second mix two time bases: none is sent."""
    from recog_ros.live import protocol
    node = make_node()
    adaptation = node.adaptation
    adaptation.process, adaptation._inbox = _Alive(), _Inbox()
    node.core.record_observations(adaptation._observations)
    for k in range(3):
        frame(node, k, CARS)
        node.step()
    adaptation._send()  # this second's rows
    assert [type(m) for m in adaptation._inbox] == [protocol.Rows]
    assert len(adaptation._inbox[0].rows) == 3 * len(CARS)
    frame(node, 3, CARS)
    node.step()
    node.core.inputs.reset()
    adaptation._send()
    assert [type(m) for m in adaptation._inbox] == [protocol.Rows, protocol.Reset]
    assert adaptation._observations.empty() and adaptation._ids == {}
    adaptation.process = None


def node_at(checkpoint, folder, map_file):
    """Start a node with adaptation at ``map_file``: return its site, its main model's weights."""
    from recog_ros.ros.node import PredictorNode
    rclpy.init(args=["--ros-args", "-p", f"checkpoint:={checkpoint}", "-p", "adaptation:=true",
                     "-p", f"adaptation_dir:={folder}", "-p", f"map_file:={map_file}"])
    node = PredictorNode(start_worker=False)
    try:
        return node.adaptation.site, {k: v.clone() for k, v in
                                      node.models.main.model.state_dict().items()}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_each_map_is_a_site_of_its_own_and_only_its_model_is_resumed(
        checkpoint, tmp_path, toy_root):
    from recog_ros.live.sites import map_digest
    from recog_ros.data.interaction import read_lanelet_map
    from recog_ros.data.interaction.lanelet_map import write_lanelet_map
    from recog_ros.data.raster import MapRaster
    from scenes import toy_map
    map_a = toy_root / "maps" / "toy_road.osm"
    shifted = toy_map()
    for way in shifted.ways:
        way.points[:, 1] += 2.0  # the same road 2 m further north: another map
    map_b = tmp_path / "other.osm"
    write_lanelet_map(shifted, map_b)
    site_a = map_digest(MapRaster.from_lanelet_map(read_lanelet_map(map_a)))
    root = tmp_path / "adapt"
    model_a = site_model(root, site_a, seed=7)
    files_a = {p: p.read_bytes() for p in (root / site_a).rglob("*") if p.is_file()}
    expected = load_checkpoint(model_a)[0].state_dict()
    configured = load_checkpoint(checkpoint)[0].state_dict()

    site, weights = node_at(checkpoint, root, map_a)
    assert site == site_a and torch.equal(weights["embed.weight"], expected["embed.weight"])
    site, weights = node_at(checkpoint, root, map_b)  # another map: the configured model
    assert site not in (site_a, NO_MAP_SITE)
    assert torch.equal(weights["embed.weight"], configured["embed.weight"])
    assert {p: p.read_bytes() for p in (root / site_a).rglob("*") if p.is_file()} == files_a
    site, weights = node_at(checkpoint, root, map_a)  # back at the first: its model again
    assert site == site_a and torch.equal(weights["embed.weight"], expected["embed.weight"])


def test_recog_sites_lists_sites_priors_and_pins_a_model(tmp_path, capsys):
    from recog_ros.tools.cli import main
    root = tmp_path / "adapt"
    first, second = site_model(root, "abc", seed=1), site_model(root, "abc", seed=2)
    lending(root, "other")
    prior = kept_prior(root, ["abc", "other"], "packaged.pt")
    assert main(["sites", str(root)]) == 0
    report = json.loads(capsys.readouterr().out)
    listed, other = report["sites"]
    assert listed["site"] == "abc" and listed["resumes"] == 2 and listed["pinned"] is None
    assert [m["path"] for m in listed["models"]] == [str(first), str(second)]
    assert other["raster_kept"] and not listed["raster_kept"]
    assert other["unreadable_store_parts"] == ["00000001.npz"]  # bytes only: named, not fatal
    kept, = report["priors"]
    assert kept["path"] == str(prior) and kept["sources"] == ["abc", "other"]
    assert report["folder_bytes"] > other["stored_bytes"] >= PRIOR_MIN_STORE_BYTES
    assert main(["sites", str(root), "--pin", "abc", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["sites"][0]["resumes"] == 1
    assert SiteFolder(root, "abc").resume().path == first
    assert main(["sites", str(root), "--pin", "abc", "9"]) == 2
    assert "no model 0009" in capsys.readouterr().err
    assert main(["sites", str(root), "--unpin", "abc"]) == 0
    assert json.loads(capsys.readouterr().out)["sites"][0]["resumes"] == 2


def offset_checkpoint(path, lateral_m: float):
    """Write a model whose every path is constant velocity shifted ``lateral_m`` sideways."""
    model = ReCoG(ModelConfig(variant="R", th=10, tf=10, output="cv_offset"))
    with torch.no_grad():
        model.fc4.weight.zero_()
        model.fc4.bias.copy_(torch.tensor([0.0, lateral_m / 10.0]))  # the network's OUTPUT_SCALE
    save_checkpoint(path, model, {})
    return path


def drifted_site_node(tmp_path):
    """
    Start a node whose site has a model learnt where traffic drifted 2 m sideways.

    The configured checkpoint (the start) is exact on straight traffic. Returns the node (no
    worker), the configured checkpoint and the drifted site model's path.
    """
    from recog_ros.ros.node import PredictorNode
    base = offset_checkpoint(tmp_path / "base.pt", 0.0)
    root = tmp_path / "adapt"
    drifted = SiteFolder(root, NO_MAP_SITE).add_model(
        lambda path: offset_checkpoint(path, 2.0), {"site": NO_MAP_SITE}).path
    rclpy.init(args=["--ros-args", "-p", f"checkpoint:={base}", "-p", "min_history_steps:=5",
                     "-p", "adaptation:=true", "-p", f"adaptation_dir:={root}",
                     "-p", "adaptation_watch_predictions:=30", "-p", "use_sim_time:=true"])
    return PredictorNode(start_worker=False), base, drifted


def test_a_swap_that_proves_worse_on_the_traffic_after_it_is_rolled_back(tmp_path, capfd):
    """A site model learnt where traffic drifted sideways, then straight traffic: undone."""
    node, base, drifted = drifted_site_node(tmp_path)
    published = []
    node.outputs.predictions.publish = published.append
    try:
        # the newest site model was resumed at start; the base goes live, then the swap comes
        node.models.swap(node.models.prepare(load_checkpoint(base)[0]), watch=False)
        original = node.models.main
        node.adaptation.setup["live"] = str(base)
        node.adaptation._swap_in(str(drifted), {"validation_ade_before_m": 1.0,
                                                "validation_ade_after_m": 0.5,
                                                "validation_samples": 100})
        assert node.models.main is not original
        for k in range(60):  # straight traffic: the drifted model is 2 m off, the base exact
            frame(node, k, CARS)
            node.step()
        _, _, values = status(node)
        assert node.models.main is original and values["swap_rollbacks"] == 1
        node.adaptation._follow_rollbacks()
        assert not drifted.exists() and drifted.with_name("0001.rolled_back.pt").is_file()
        assert node.adaptation.setup["live"] == str(base)
        assert "rolled back the swap of the main model" in capfd.readouterr().err
        frame(node, 60, CARS)
        node.step()
        from rclpy.serialization import deserialize_message
        from trajectory_msgs.msg import MultiDOFJointTrajectory
        last = deserialize_message(published[-1], MultiDOFJointTrajectory)
        lanes = [[p.transforms[i].translation.y for p in last.points] for i in range(3)]
        assert np.allclose(lanes, np.array(lanes)[:, :1], atol=1e-6)  # straight again
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_a_resumed_site_model_worse_than_the_start_goes_back_to_the_start(tmp_path, capfd):
    """No swap to watch: the model resumed at start-up is judged against the configured one."""
    node, base, drifted = drifted_site_node(tmp_path)
    node.outputs.predictions.publish = lambda raw: None
    try:
        assert node.adaptation.setup["live"] == str(drifted)
        started = node.models.started["main"]
        assert node.models.main is not started and node.adaptation.start_path == str(base)
        for k in range(60):  # straight traffic: the resumed model is 2 m off, the start exact
            frame(node, k, CARS)
            node.step()
        _, _, values = status(node)
        assert node.models.main is started and values["swap_start_rollbacks"] == 1
        node.adaptation._follow_rollbacks()
        assert drifted.with_name("0001.rolled_back.pt").is_file() and base.is_file()
        assert node.adaptation.setup["live"] == str(base)
        assert "to the one the site started from" in capfd.readouterr().err
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
