"""
Run the ``predictor`` node on a bag the way a stack would, and record what a planner receives.

The node runs as its own process (use_sim_time, a private ROS_DOMAIN_ID) with every other
setting at its default, so it learns the bag's site live; unless the caller names an
``adaptation_dir`` (or freezes it with ``adaptation:=false``) it learns in a temporary folder
removed afterwards, so that no session resumes what an earlier one learnt and none writes into
the user's home. The bag is replayed with /clock by :class:`replay.BagPlayer`; a listener node
subscribes to the predictions, the diagnostics and the processing times.
"""
from __future__ import annotations

import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from trajectory_msgs.msg import MultiDOFJointTrajectory

from .replay import BagPlayer


def _listen(node, records: dict) -> None:
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

    def on_prediction(msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        paths = np.array([[[t.translation.x, t.translation.y] for t in p.transforms]
                          for p in msg.points])
        records["predictions"].append((stamp, list(msg.joint_names),
                                       paths.transpose(1, 0, 2) if paths.size else paths))

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == "recog_ros/predictor":
                records["diagnostics"].append({kv.key: kv.value for kv in status.values})

    node.create_subscription(MultiDOFJointTrajectory, "/predictor/predictions", on_prediction,
                             reliable)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, reliable)
    node.create_subscription(Float64, "/predictor/debug/processing_time_ms",
                             lambda m: records["processing_ms"].append(m.data), reliable)


class _Lockstep:
    """Hold each frame back until the node predicted the one two frames before it."""

    def __init__(self, records: dict, timeout_s: float):
        self.records, self.timeout_s = records, timeout_s
        self.frames: list[int] = []

    def predicted(self) -> set[int]:
        return {stamp for stamp, _, _ in self.records["predictions"]}

    def __call__(self, log_ns: int) -> None:
        # frame k - 1 is complete once frame k began at the latest; so before frame k + 1, the
        # node must have predicted frame k - 1 (or have had the time to)
        if len(self.frames) >= 2:
            awaited, deadline = self.frames[-2], time.monotonic() + self.timeout_s
            while awaited not in self.predicted() and time.monotonic() < deadline:
                time.sleep(0.002)
        self.frames.append(log_ns)


def _start_node(checkpoint: str | None, extra_params, domain: int) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    params = ["-p", "use_sim_time:=true", *extra_params]
    if checkpoint:
        params += ["-p", f"checkpoint:={checkpoint}"]
    return subprocess.Popen([sys.executable, "-m", "recog_ros.ros.node", "--ros-args", *params],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_peers(predictor, player, listener, timeout_s: float) -> None:
    objects = player.publishers_by_topic["/tracking/objects"]
    deadline = time.monotonic() + timeout_s
    while (objects.get_subscription_count() == 0
           or listener.count_publishers("/predictor/predictions") == 0):
        if predictor.poll() is not None:
            raise RuntimeError(f"predictor exited early:\n{predictor.stdout.read()}")
        if time.monotonic() > deadline:
            raise RuntimeError("predictor did not come up in time")
        time.sleep(0.2)
    time.sleep(1.0)


def _wait_for_last_frame(records: dict, last_ns: int | None, timeout_s: float) -> None:
    """Wait until the diagnostics report the last frame's prediction (or ``timeout_s``)."""
    if last_ns is None:
        return
    stamp = f"{last_ns / 1e9:.3f}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(d.get("prediction_stamp_s") == stamp for d in records["diagnostics"][-3:]):
            return
        time.sleep(0.05)


def _stop(predictor: subprocess.Popen) -> str:
    predictor.send_signal(signal.SIGINT)
    try:
        log, _ = predictor.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        predictor.kill()
        log, _ = predictor.communicate()
    return log


def run_node_on_bag(bag: Path, rate: float = 2.0, checkpoint: str | None = None,
                    extra_params: list[str] = (),
                    domain_id: int | None = None, timeout_s: float = 120.0,
                    duration_s: float | None = None, lockstep: bool = False,
                    before_stop=None) -> dict:
    """
    Start the predictor, replay the bag into it, and return what a subscriber received.

    ``duration_s`` replays only the bag's first seconds. ``lockstep`` holds each
    frame back until the node predicted the one two frames before (a replay that waits for the
    node, so a slow host loses nothing); otherwise the bag plays at ``rate`` as a stack's would.
    Either way, the end waits until the node reported the last frame (or 30 s), then calls
    ``before_stop`` (if given) while the node still runs: a subscriber of its own that is
    still reading must not lose what the node had sent when it stops.
    """
    domain = domain_id if domain_id is not None else random.randint(1, 200)
    scratch = None
    if not any(p.startswith(("adaptation:=", "adaptation_dir:=")) for p in extra_params):
        scratch = tempfile.mkdtemp(prefix="recog_adaptation_")
        extra_params = [*extra_params, "-p", f"adaptation_dir:={scratch}"]
    try:
        return _session(bag, rate, checkpoint, extra_params, domain, timeout_s, duration_s,
                        lockstep, before_stop)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def _session(bag, rate, checkpoint, extra_params, domain, timeout_s, duration_s, lockstep,
             before_stop) -> dict:
    predictor = _start_node(checkpoint, extra_params, domain)
    records = {"predictions": [], "diagnostics": [], "processing_ms": []}
    rclpy.init()
    listener = rclpy.create_node("recog_demo_listener")
    player = BagPlayer(bag, rate)
    executor = SingleThreadedExecutor()
    executor.add_node(listener)
    _listen(listener, records)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    gate = _Lockstep(records, timeout_s=10.0)
    try:
        _wait_for_peers(predictor, player, listener, timeout_s)
        published = player.play_once(duration_s=duration_s,
                                     before_frame=gate if lockstep else gate.frames.append)
        _wait_for_last_frame(records, gate.frames[-1] if gate.frames else None, 30.0)
        if before_stop is not None:
            before_stop()
    finally:
        stop.set()
        thread.join(timeout=5)
        log = _stop(predictor)
        executor.shutdown()
        player.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown()
    records["published"] = published
    records["log"] = log
    return records
