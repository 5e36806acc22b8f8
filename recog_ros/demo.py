"""The README's main job: replay a bundled bag into the predictor node and report what it did.

Starts ``predictor`` as its own process (use_sim_time, a private ROS_DOMAIN_ID), replays the bag
with /clock, listens like a planner would, then prints a summary (targets per tick, processing
time p50/p95, realized ADE/FDE of the model and of constant velocity against the bag's own future)
and writes a PNG of predicted paths over the map.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .bag import read_bag


def _listen(node, records: dict) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

    def on_prediction(msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        paths = np.array([[[t.translation.x, t.translation.y] for t in p.transforms] for p in msg.points])
        records["predictions"].append((stamp, list(msg.joint_names), paths.transpose(1, 0, 2) if paths.size else paths))

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == "recog_ros/predictor":
                records["diagnostics"].append({kv.key: kv.value for kv in status.values})

    node.create_subscription(MultiDOFJointTrajectory, "/predictor/predictions", on_prediction, reliable)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, reliable)
    node.create_subscription(Float64, "/predictor/debug/processing_time_ms",
                             lambda m: records["processing_ms"].append(m.data), reliable)


def run_node_on_bag(bag: Path, rate: float = 2.0, checkpoint: str | None = None, extra_params: list[str] = (),
                    domain_id: int | None = None, timeout_s: float = 120.0) -> dict:
    """Start the predictor, replay the bag into it, return what a subscriber received."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from .replay import BagPlayer

    domain = domain_id if domain_id is not None else random.randint(1, 200)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    params = ["-p", "use_sim_time:=true", *extra_params]
    if checkpoint:
        params += ["-p", f"checkpoint:={checkpoint}"]
    predictor = subprocess.Popen([sys.executable, "-m", "recog_ros.node", "--ros-args", *params], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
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
    try:
        objects = player.publishers_by_topic["/tracking/objects"]
        deadline = time.monotonic() + timeout_s
        while objects.get_subscription_count() == 0 or listener.count_publishers("/predictor/predictions") == 0:
            if predictor.poll() is not None:
                raise RuntimeError(f"predictor exited early:\n{predictor.stdout.read()}")
            if time.monotonic() > deadline:
                raise RuntimeError("predictor did not come up in time")
            time.sleep(0.2)
        time.sleep(1.0)
        published = player.play_once()
        time.sleep(1.5)
    finally:
        stop.set()
        thread.join(timeout=5)
        predictor.send_signal(signal.SIGINT)
        try:
            log, _ = predictor.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            predictor.kill()
            log, _ = predictor.communicate()
        executor.shutdown()
        player.destroy_node()
        listener.destroy_node()
        rclpy.try_shutdown()
    records["published"] = published
    records["log"] = log
    return records


def summarise(records: dict) -> dict:
    predictions = records["predictions"]
    targets = np.array([len(labels) for _, labels, _ in predictions])
    processing = np.array(records["processing_ms"]) if records["processing_ms"] else np.array([np.nan])
    last = records["diagnostics"][-1] if records["diagnostics"] else {}
    return {"ticks": len(predictions), "messages_replayed": records.get("published"),
            "targets_per_tick_mean": round(float(targets.mean()), 2) if targets.size else 0.0,
            "targets_per_tick_max": int(targets.max()) if targets.size else 0,
            "processing_time_ms_p50": round(float(np.percentile(processing, 50)), 2),
            "processing_time_ms_p95": round(float(np.percentile(processing, 95)), 2),
            # every prediction whose 5 s future the bag contains, scored by the node itself
            "realized_ade_m": float(last.get("cumulative_ade_m", "nan")),
            "realized_fde_m": float(last.get("cumulative_fde_m", "nan")),
            "realized_cv_ade_m": float(last.get("cumulative_cv_ade_m", "nan")),
            "realized_cv_fde_m": float(last.get("cumulative_cv_fde_m", "nan")),
            "realized_samples": int(last.get("cumulative_samples", 0)),
            "fallbacks_last_tick": int(last.get("fallbacks", 0))}


def plot_predictions_over_map(bag: Path, records: dict, out: Path, ticks: int = 4) -> Path:
    from .plotting import _figure, draw_raster

    tracks, raster = read_bag(bag)
    plt, fig = _figure((12, 12))
    end_ns = int(tracks.timestamp_ms.max()) * 1_000_000
    # ticks whose whole predicted horizon lies inside the bag, so the truth can be drawn
    busy = [p for p in records["predictions"] if len(p[1]) and p[0] + (p[2].shape[1] - 1) * 100_000_000 <= end_ns]
    chosen = [busy[int(i)] for i in np.linspace(len(busy) // 4, len(busy) - 1, min(ticks, len(busy)))] if busy else []
    for k, (stamp, labels, paths) in enumerate(chosen):
        ax = fig.add_subplot(2, 2, k + 1)
        draw_raster(ax, raster)
        frame_ms = int(round(stamp / 1e6))
        for i, label in enumerate(labels):
            track = int(label.rpartition("/")[2])
            rows = tracks.track_id == track
            future = rows & (tracks.timestamp_ms > frame_ms) & (tracks.timestamp_ms <= frame_ms + 5000)
            past = rows & (tracks.timestamp_ms <= frame_ms) & (tracks.timestamp_ms > frame_ms - 3000)
            ax.plot(tracks.x[past], tracks.y[past], "k-", lw=1.5)
            ax.plot(tracks.x[future], tracks.y[future], "g-", lw=1.5)
            ax.plot(paths[i, :, 0], paths[i, :, 1], "r--", lw=1.5)
        xy = np.concatenate([p for p in paths]) if len(labels) else np.zeros((1, 2))
        ax.set_xlim(xy[:, 0].min() - 15, xy[:, 0].max() + 15)
        ax.set_ylim(xy[:, 1].min() - 15, xy[:, 1].max() + 15)
        ax.set_aspect("equal")
        ax.set_title(f"t = {stamp / 1e9:.1f} s: {len(labels)} targets (black past, green truth, red ReCoG)", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def run_demo(bag: Path, out: Path, rate: float = 2.0, checkpoint: str | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    print(f"replaying {bag} into the predictor at {rate}x (use_sim_time) ...", flush=True)
    records = run_node_on_bag(bag, rate, checkpoint)
    summary = {"bag": str(bag), **summarise(records)}
    summary["picture"] = str(plot_predictions_over_map(bag, records, out / "predictions.png"))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "predictor.log").write_text(records["log"])
    print(json.dumps(summary, indent=2))
    if summary["ticks"] == 0:
        print("error: no prediction arrived; see", out / "predictor.log", file=sys.stderr)
        return 1
    return 0
