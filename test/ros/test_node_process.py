"""
The node as a process: clean shutdown while input flows, clear start-up errors, exit codes.

Each test runs ``python -m recog_ros.ros.node`` as its own process on a private ROS domain and
talks to it over DDS, as a launch file and a tracker would.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time

from msg_adapters import ObjectState, state_to_odometry
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from recog_ros.model.checkpoint import PACKAGED
from trajectory_msgs.msg import MultiDOFJointTrajectory

pytestmark = pytest.mark.slow
NOISE = ("Traceback", "Exception", "RCLError", "context is invalid")
HANG_S = 30.0  # a node that has not ended by then hangs (how fast it ends is not judged here)


def private_domain() -> dict:
    """Return the environment with a ROS domain of its own (other tests draw from 1-200)."""
    return dict(os.environ, ROS_DOMAIN_ID=str(random.randint(201, 230)))


def start_node(checkpoint, domain: int, *params: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    args = [sys.executable, "-m", "recog_ros.ros.node", "--ros-args", "-p",
            f"checkpoint:={checkpoint}", "-p", "min_history_steps:=5"]
    for param in params:
        args += ["-p", param]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


@pytest.mark.parametrize("signal_number, adaptation",
                         [(signal.SIGINT, False), (signal.SIGTERM, False), (signal.SIGINT, True)],
                         ids=["SIGINT", "SIGTERM", "SIGINT-adaptation-worker"])
def test_a_signal_while_input_flows_stops_cleanly(checkpoint, signal_number, adaptation,
                                                  monkeypatch, tmp_path):
    """The process ends by itself with status 0 and nothing noisy; 30 s is a hang guard only."""
    domain = random.randint(1, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    params = (["adaptation:=true", f"adaptation_dir:={tmp_path / 'site'}"] if adaptation
              else ["adaptation:=false"])  # learning is on by default: off, no worker
    node = start_node(checkpoint, domain, *params)
    rclpy.init()
    peer = rclpy.create_node("recog_shutdown_peer")
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    objects = peer.create_publisher(Odometry, "/tracking/objects", reliable)
    received = []
    peer.create_subscription(MultiDOFJointTrajectory, "/predictor/predictions",
                             lambda msg: received.append(msg), reliable)
    stop = threading.Event()

    def track():  # a 20 Hz tracker of five cars, on until the test ends
        k = 0
        while not stop.is_set():
            stamp = peer.get_clock().now().nanoseconds
            for i in range(5):
                objects.publish(state_to_odometry(ObjectState(
                    f"car/{i}", "car", stamp, 0.5 * k, 4.0 * i, 10.0, 0.0, 0.0)))
            k += 1
            time.sleep(0.05)
    tracker = threading.Thread(target=track, daemon=True)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(peer)
    try:
        tracker.start()
        deadline = time.monotonic() + 90
        while len(received) < 10 and time.monotonic() < deadline and node.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        assert len(received) >= 10, node.communicate(timeout=10)
        sent = time.monotonic()
        node.send_signal(signal_number)
        while node.poll() is None and time.monotonic() - sent < HANG_S:
            executor.spin_once(timeout_sec=0.02)  # input keeps flowing meanwhile
        ended = node.poll() is not None
        out, err = node.communicate(timeout=HANG_S) if ended else ("", "")
    finally:
        stop.set()
        tracker.join(timeout=5)
        if node.poll() is None:
            node.kill()
        executor.shutdown()
        peer.destroy_node()
        rclpy.try_shutdown()
    assert ended, f"the node did not end within {HANG_S} s of the signal"
    assert node.returncode == 0, err[-2000:]
    assert not [word for word in NOISE if word in out + err], (out + err)[-3000:]


def _checkpoints(tmp_path):
    import torch
    good = PACKAGED.read_bytes()
    (tmp_path / "random.pt").write_bytes(random.Random(0).randbytes(4096))
    (tmp_path / "truncated.pt").write_bytes(good[:len(good) // 3])
    (tmp_path / "empty.pt").write_bytes(b"")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other_format.pt")
    return {"random": "not a checkpoint file", "truncated": "truncated or corrupt",
            "empty": "empty file", "other_format": "not a recog_ros checkpoint",
            "missing": "checkpoint not found"}


def test_a_bad_checkpoint_is_one_line_naming_the_file_and_exit_two(tmp_path):
    reasons = _checkpoints(tmp_path)
    for name, reason in reasons.items():
        path = tmp_path / f"{name}.pt"
        run = subprocess.run([sys.executable, "-m", "recog_ros.ros.node", "--ros-args", "-p",
                              f"checkpoint:={path}"], capture_output=True, text=True,
                             timeout=120, env=private_domain())
        lines = [line for line in run.stderr.splitlines() if line.strip()]
        assert run.returncode == 2, (name, run.stderr[-2000:])
        assert len(lines) == 1 and lines[0].startswith("predictor: error: "), (name, lines)
        assert str(path) in lines[0] and reason in lines[0], (name, lines)
        assert "torch" not in lines[0].replace("torch zip", ""), (name, lines)


def test_a_worker_that_cannot_go_on_ends_the_process_non_zero(checkpoint):
    """Every tick failing: logged, then the process exits 1 for a respawning launch."""
    code = ("import sys; from recog_ros.ros import tick_loop; tick_loop.MAX_FAILED_STEPS = 5\n"
            "def broken(self, *args): raise RuntimeError('injected: every tick fails')\n"
            "tick_loop.TickLoop.step = broken\n"
            "from recog_ros.ros.node import main; main(sys.argv[1:])\n")
    run = subprocess.run([sys.executable, "-c", code, "--ros-args", "-p",
                          f"checkpoint:={checkpoint}"], capture_output=True, text=True,
                         timeout=120, env=private_domain())
    assert run.returncode == 1, run.stderr[-2000:]
    assert "cannot go on" in run.stderr and "injected: every tick fails" in run.stderr
    assert run.stderr.count("Traceback") == 1  # the first failure, with its traceback, once


def test_the_soak_keeps_every_tick_alive_on_faulty_input(checkpoint):
    """``recog soak`` for a short while: the same checks as the 10-minute run."""
    from recog_ros.ros.soak import run_soak
    summary = run_soak(0.3, seed=1, checkpoint=str(checkpoint), domain_id=random.randint(201, 230))
    assert summary["ok"], summary
    assert summary["rejected"].get("malformed", 0) > 0 and summary["markers"] > 0
