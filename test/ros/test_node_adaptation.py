"""Live adaptation through the node's real callbacks: samples, resume, a dead worker, the swap."""
from __future__ import annotations

import os
import signal
import threading
import time

from msg_adapters import ObjectState, state_to_odometry
from node_harness import BASE, frame, send, set_clock, status
import numpy as np
import rclpy
from recog_ros.common.errors import RecogError
from recog_ros.learning.live import SampleRecorder
from recog_ros.learning.samples import build_recording_samples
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
    node = make_node()
    node.core.recorded = []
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
    recorder.add(node.adaptation.rows(node.core.recorded))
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


def site_model(folder, th=10, tf=10, seed=1):
    torch.manual_seed(seed)
    folder.mkdir(parents=True, exist_ok=True)
    save_checkpoint(folder / "site.pt", ReCoG(ModelConfig(th=th, tf=tf)), {})
    return folder / "site.pt"


def test_a_restarted_node_starts_from_the_site_model_it_accepted(make_node, tmp_path):
    path = site_model(tmp_path / "site")
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}")
    assert node.adaptation.setup["live"] == str(path)
    _, _, values = status(node)
    assert values["adaptation"] == "on" and values["adaptation_live_model"] == str(path)
    expected, _ = load_checkpoint(path)
    runner = node.core.forward.runner
    assert torch.equal(runner.model.state_dict()["embed.weight"],
                       expected.state_dict()["embed.weight"])


def test_a_site_model_of_another_horizon_is_named_and_left(make_node, tmp_path):
    site_model(tmp_path / "site", th=20)
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}")
    assert node.adaptation.setup["live"] != str(tmp_path / "site" / "site.pt")
    assert node.core.config.th == 10


def test_a_site_model_of_another_mode_count_is_not_resumed(tmp_path):
    from recog_ros.ros.adaptation import resume_adapted
    configured = tmp_path / "k1.pt"
    save_checkpoint(configured, ReCoG(ModelConfig(th=10, tf=10)), {})
    adapted = tmp_path / "site.pt"
    save_checkpoint(adapted, ReCoG(ModelConfig(th=10, tf=10, modes=3)), {})
    model, why = resume_adapted(adapted, str(configured))
    assert model is None and "K=3, the checkpoint GH Th=10 Tf=10 K=1" in why


def test_killing_the_worker_leaves_the_node_predicting_and_says_so(make_node, tmp_path):
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}")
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
    path = site_model(tmp_path / "site")
    release, preparing = threading.Event(), threading.Event()
    prepare = node.core.prepare_runner

    def slow_prepare(model):
        preparing.set()
        release.wait(30)
        return prepare(model)

    monkeypatch.setattr(node.core, "prepare_runner", slow_prepare)
    old = node.core.forward.runner
    summary = {"validation_ade_before_m": 1.0, "validation_ade_after_m": 0.9,
               "validation_samples": 10}
    swapping = threading.Thread(target=node.adaptation._swap_in, args=(str(path), summary))
    swapping.start()
    preparing.wait(30)
    for k in range(30):  # the ticks go on on the old model while the new one is prepared
        frame(node, k, CARS)
        node.step()
    assert node.published["predictions"][-1].joint_names == CARS
    assert node.core.forward.runner is old
    release.set()
    swapping.join(30)
    assert node.core.forward.runner is not old and node.adaptation.swaps == 1
    frame(node, 30, CARS)
    node.step()
    assert node.published["predictions"][-1].joint_names == CARS


def test_turning_adaptation_off_stops_the_worker_and_keeps_the_live_model(make_node, tmp_path):
    from rclpy.parameter import Parameter
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}")
    wait_for(lambda: node.adaptation.process is not None and node.adaptation.process.is_alive())
    process, runner = node.adaptation.process, node.core.forward.runner
    node.set_parameters([Parameter("adaptation", value=False)])
    assert not process.is_alive() and node.adaptation.process is None
    assert node.core.forward.runner is runner and node.core.recorded is None
    assert status(node)[2]["adaptation"] == "off"


def test_an_unwritable_adaptation_dir_is_refused_in_one_line(make_node, tmp_path):
    from rclpy.parameter import Parameter
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    try:
        make_node("adaptation:=true", f"adaptation_dir:={blocker / 'site'}")
    except RecogError as error:
        assert "cannot write there" in str(error) and "\n" not in str(error)
    else:
        raise AssertionError("a node started with an unwritable adaptation_dir")
    rclpy.try_shutdown()
    node = make_node(f"adaptation_dir:={blocker / 'site'}")
    result, = node.set_parameters([Parameter("adaptation", value=True)])
    assert not result.successful and "cannot write there" in result.reason
    assert not node.adaptation.running


def test_a_failure_in_the_adaptation_thread_is_caught_counted_and_survived(
        make_node, tmp_path, monkeypatch):
    node = make_node("adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}")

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
    node = make_node()
    adaptation = node.adaptation
    adaptation.process, adaptation._inbox = _Alive(), _Inbox()
    node.core.recorded = []
    for k in range(3):
        frame(node, k, CARS)
        node.step()
    adaptation._send()  # takes this second's rows
    adaptation._send()  # sends them
    assert [kind for kind, _ in adaptation._inbox] == ["rows"]
    frame(node, 3, CARS)
    node.step()
    node.core.reset()
    adaptation._send()
    assert [kind for kind, _ in adaptation._inbox] == ["rows", "reset"]
    assert adaptation._pending == [] and adaptation._ids == {}
    adaptation.process = None
