"""The ``predictor`` node (DESIGN.md section 4): tracked objects in, ReCoG predictions out.

Inputs are translated by ``msg_adapters``; the tick itself is :class:`predictor_core.Predictor`.
A bad message is logged (throttled, naming the object and field) and dropped; every other
object is still served. Outputs are reliable; a prediction is published every tick, also empty.
"""
from __future__ import annotations

import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import AdapterError, occupancy_grid_to_raster, odometry_to_state
from msg_adapters.markers import marker_array_to_states
from msg_adapters.time import ns_to_stamp
from msg_adapters.trajectory import encode_predictions_cdr

from . import cpu_kernels
from .checkpoint import load_checkpoint
from .errors import RecogError
from .predictor_core import Predictor
from .runtime import configure_inference_threads, tune_allocator

DIAGNOSTIC_NAME = "recog_ros/predictor"
FALLBACKS = ("constant_velocity", "none")
INPUT_QUEUE_DEPTH = 2000
MARKER_POINT_STRIDE = 5  # every 0.5 s: enough for a line in RViz, a fifth of the message


def _descriptor(description: str, float_range=None, int_range=None, read_only=False) -> ParameterDescriptor:
    d = ParameterDescriptor(description=description, read_only=read_only)
    if float_range:
        d.floating_point_range = [FloatingPointRange(from_value=float_range[0], to_value=float_range[1])]
    if int_range:
        d.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    return d


class PredictorNode(Node):
    def __init__(self):
        super().__init__("predictor")
        # registered first, so values given at start-up (--params-file, -p) are validated too
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.declare_parameter("checkpoint", "", _descriptor(
            "model checkpoint file; empty = the packaged GH model", read_only=True))
        self.declare_parameter("rate_hz", 10.0, _descriptor("tick rate (sim time with use_sim_time)", (0.5, 50.0), read_only=True))
        self.declare_parameter("neighbour_radius_m", 20.0, _descriptor("neighbours within this distance join a target's graph", (1.0, 100.0)))
        self.declare_parameter("history_timeout_s", 1.0, _descriptor("forget objects unseen for this long (message time)", (0.1, 30.0)))
        self.declare_parameter("min_history_steps", 10, _descriptor("0.1 s steps of history a target needs for the model; fewer get the fallback", int_range=(1, 100)))
        self.declare_parameter("fallback", "constant_velocity", _descriptor("for targets the model does not cover: constant_velocity | none"))
        self.declare_parameter("device", "cpu", _descriptor("torch device: cpu | cuda", read_only=True))
        self.declare_parameter("max_targets", 0, _descriptor("model targets per tick, most recently updated first; 0 = all", int_range=(0, 10000)))
        self.declare_parameter("target_agent_types", ["car"], _descriptor("agent types that are predicted (the part of child_frame_id before the id)"))
        self.declare_parameter("map_file", "", _descriptor("Lanelet2 OSM to rasterize instead of waiting for /map", read_only=True))
        self.declare_parameter("map_frame", "map", _descriptor("the only accepted input frame_id", read_only=True))
        self.declare_parameter("inference_threads", 0, _descriptor(
            "CPU threads running the model, each one shard of the targets; 0 = one per core, at most 4",
            int_range=(0, 256), read_only=True))

        p = self.get_parameter
        checkpoint = p("checkpoint").value or None
        device = p("device").value
        if device not in ("cpu", "cuda"):
            raise RecogError(f"parameter device must be 'cpu' or 'cuda', got {device!r}")
        model, payload = load_checkpoint(checkpoint, device)
        self.frame = p("map_frame").value
        raster = None
        if p("map_file").value:
            from .interaction import read_lanelet_map
            from .raster import MapRaster
            raster = MapRaster.from_lanelet_map(read_lanelet_map(p("map_file").value))
        threads, threads_line = (configure_inference_threads(p("inference_threads").value) if device == "cpu"
                                 else (1, "inference: one forward pass per tick on cuda"))
        self.core = Predictor(model, raster, p("neighbour_radius_m").value, p("min_history_steps").value,
                              p("fallback").value, p("max_targets").value,
                              tuple(p("target_agent_types").value), p("history_timeout_s").value, device,
                              threads)
        config = model.config
        self.core.warm_up()  # the first forward pass allocates; keep that out of the first tick
        self.get_logger().info(
            f"model {config.variant}/{config.rnn}/{config.gnn}/{config.inputs} Th={config.th} Tf={config.tf} "
            f"from {checkpoint or 'the packaged checkpoint'}; map: {'map_file' if raster else 'waiting for /map'}")
        self.get_logger().info(threads_line)
        self._warned_no_map = False
        self._rejected = 0
        self._overruns = 0
        self._last_tick_ms = 0.0
        self._last_latency_ms = float("nan")
        self._last_input_wall: float | None = None

        # one message per object per update: room for 1 s of 100+ objects while a tick runs
        inputs = QoSProfile(depth=INPUT_QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                            history=HistoryPolicy.KEEP_LAST)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
        outputs = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.create_subscription(Odometry, "/tracking/objects", self._on_odometry, inputs)
        self.create_subscription(MarkerArray, "/tracking/markers", self._on_markers, inputs)
        self.create_subscription(OccupancyGrid, "/map", self._on_map, latched)
        self.pub_predictions = self.create_publisher(MultiDOFJointTrajectory, "~/predictions", outputs)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", outputs)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", outputs)
        self.pub_time = self.create_publisher(Float64, "~/debug/processing_time_ms", outputs)
        self.timer = self.create_timer(1.0 / p("rate_hz").value, self._on_tick)
        self._period_ms = 1000.0 / p("rate_hz").value

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        for param in parameters:
            if param.name == "fallback" and param.value not in FALLBACKS:
                return SetParametersResult(successful=False, reason=f"fallback must be one of {FALLBACKS}")
            if param.name == "device" and param.value not in ("cpu", "cuda"):
                return SetParametersResult(successful=False, reason="device must be 'cpu' or 'cuda'")
            if param.name == "target_agent_types" and (not param.value or any(not t for t in param.value)):
                return SetParametersResult(successful=False, reason="target_agent_types needs non-empty names")
        core = getattr(self, "core", None)
        if core is not None:  # live updates of the tunable ones
            for param in parameters:
                if param.name == "neighbour_radius_m":
                    core.radius_m = param.value
                elif param.name == "min_history_steps":
                    core.min_history_steps = param.value
                elif param.name == "fallback":
                    core.fallback = param.value
                elif param.name == "max_targets":
                    core.max_targets = param.value
                elif param.name == "target_agent_types":
                    core.target_agent_types = tuple(param.value)
                elif param.name == "history_timeout_s":
                    core.buffers.timeout_ns = int(param.value * 1e9)
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- inputs
    def _reject(self, error: Exception) -> None:
        self._rejected += 1
        self.get_logger().warning(f"dropped input: {error}", throttle_duration_sec=2.0)

    def _store(self, state) -> None:
        try:
            outcome = self.core.observe(state.label, state.agent_type, state.stamp_ns, state.x, state.y,
                                        state.vx, state.vy, state.yaw)
        except OverflowError as error:
            self._reject(error)
            return
        if outcome == "reset":
            self.get_logger().warning("input stamps jumped back by more than 1 s (bag looped or /clock "
                                      "reset): cleared all history")
        elif outcome == "out_of_order":
            self._reject(AdapterError(f"object {state.label!r}: stamp {state.stamp_ns} ns is older than its "
                                      "newest observation"))
        self._last_input_wall = time.monotonic()

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            state = odometry_to_state(msg, self.frame)
        except AdapterError as error:
            self._reject(error)
            return
        self._store(state)

    def _on_markers(self, msg: MarkerArray) -> None:
        states, errors = marker_array_to_states(msg, self.core.buffers, self.frame)
        for error in errors:
            self._reject(error)
        for state in states:
            self._store(state)

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            self.core.raster = occupancy_grid_to_raster(msg)
        except RecogError as error:
            self.get_logger().error(f"/map rejected, keeping the previous map: {error}")
            return
        self.get_logger().info(f"map received: {msg.info.width} x {msg.info.height} cells at {msg.info.resolution:.2f} m")

    def destroy_node(self) -> None:
        core = getattr(self, "core", None)
        if core is not None:
            core.close()
        super().destroy_node()

    # ---------------------------------------------------------------- tick
    def _on_tick(self) -> None:
        started = time.perf_counter()
        if self.core.raster is None and self.core.config.variant == "GH" and not self._warned_no_map:
            self.get_logger().warning("no map yet (neither /map nor map_file): predicting with an empty map node")
            self._warned_no_map = True
        try:
            result = self.core.tick()
        except Exception as error:  # a tick must never take the node down
            self.get_logger().error(f"tick failed, publishing no targets: {error!r}", throttle_duration_sec=2.0)
            result = None
        stamp_ns = result.stamp_ns if result is not None and result.stamp_ns else self.get_clock().now().nanoseconds
        self.pub_predictions.publish(self._trajectory(result, stamp_ns))
        if self.pub_markers.get_subscription_count():  # visual only: skip the work when unwatched
            self.pub_markers.publish(self._markers(result, stamp_ns))
        elapsed_ms = (time.perf_counter() - started) * 1e3
        if elapsed_ms > self._period_ms:
            self._overruns += 1
        if self._last_input_wall is not None:
            self._last_latency_ms = (time.monotonic() - self._last_input_wall) * 1e3
        self._last_tick_ms = elapsed_ms
        self.pub_time.publish(Float64(data=elapsed_ms))
        self.pub_diagnostics.publish(self._diagnostics(result, stamp_ns))

    def _trajectory(self, result, stamp_ns: int) -> bytes:
        """CDR bytes of the MultiDOFJointTrajectory (vectorised; see msg_adapters.trajectory)."""
        if result is None or not result.labels:
            return encode_predictions_cdr(stamp_ns, self.frame, [], None, None, None)
        return encode_predictions_cdr(stamp_ns, self.frame, result.labels, result.paths, result.yaws,
                                      result.velocities)

    def _markers(self, result, stamp_ns: int) -> MarkerArray:
        clear = Marker(action=Marker.DELETEALL)
        clear.header.frame_id = self.frame
        markers = [clear]
        if result is not None:
            stamp = ns_to_stamp(stamp_ns)
            for i, label in enumerate(result.labels):
                track = label.rpartition("/")[2]
                marker_id = int(track) if track.isdigit() else abs(hash(label)) % 2**31
                line = Marker(ns="recog", id=marker_id, type=Marker.LINE_STRIP, action=Marker.ADD)
                line.header.frame_id, line.header.stamp = self.frame, stamp
                line.scale.x = 0.3
                line.color.a, line.color.r, line.color.g = 1.0, float(result.fallback[i]), 0.6
                line.pose.orientation.w = 1.0
                line.points = [Point(x=x, y=y) for x, y in result.paths[i, ::MARKER_POINT_STRIDE].tolist()]
                text = Marker(ns="recog_label", id=marker_id, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
                text.header = line.header
                text.pose.position.x, text.pose.position.y = float(result.paths[i, 0, 0]), float(result.paths[i, 0, 1])
                text.pose.position.z = 2.0
                text.pose.orientation.w = 1.0
                text.scale.z = 1.5
                text.color.a = text.color.r = text.color.g = text.color.b = 1.0
                text.text = label + (" (cv)" if result.fallback[i] else "")
                markers += [line, text]
        return MarkerArray(markers=markers)

    def _diagnostics(self, result, stamp_ns: int) -> DiagnosticArray:
        ade, fde, n = self.core.accuracy.summary()
        cv_ade, cv_fde, _ = self.core.cv_accuracy.summary()
        total_ade, total_fde, total_n = self.core.accuracy.cumulative()
        total_cv_ade, total_cv_fde, _ = self.core.cv_accuracy.cumulative()
        targets = 0 if result is None else len(result.labels)
        fallbacks = 0 if result is None else int(result.fallback.sum())
        status = DiagnosticStatus(name=DIAGNOSTIC_NAME, hardware_id="recog_ros")
        status.level = DiagnosticStatus.OK if result is not None else DiagnosticStatus.ERROR
        status.message = "ok" if result is not None else "tick failed"
        if self._warned_no_map and self.core.raster is None:
            status.level, status.message = DiagnosticStatus.WARN, "no map: map node empty"
        values = {
            "tracks_held": 0 if result is None else result.tracks_held, "targets_predicted": targets,
            "fallbacks": fallbacks, "processing_time_ms": f"{self._last_tick_ms:.2f}",
            "input_to_output_latency_ms": f"{self._last_latency_ms:.2f}", "overruns": self._overruns,
            "rejected_inputs": self._rejected, "realized_ade_m": f"{ade:.3f}", "realized_fde_m": f"{fde:.3f}",
            "realized_samples": n, "realized_cv_ade_m": f"{cv_ade:.3f}", "realized_cv_fde_m": f"{cv_fde:.3f}",
            "cumulative_ade_m": f"{total_ade:.3f}", "cumulative_fde_m": f"{total_fde:.3f}",
            "cumulative_samples": total_n, "cumulative_cv_ade_m": f"{total_cv_ade:.3f}",
            "cumulative_cv_fde_m": f"{total_cv_fde:.3f}"}
        if result is not None:
            values.update({f"time_{k}": f"{v:.2f}" for k, v in result.timings_ms.items()})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = ns_to_stamp(stamp_ns)
        return msg


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        allocator = tune_allocator()
        node = PredictorNode()
        node.get_logger().info(allocator)
        node.get_logger().info(cpu_kernels.describe())
        rclpy.spin(node)
    except (RecogError, InvalidParameterValueException) as error:
        print(f"predictor: error: {error}", file=sys.stderr)
        raise SystemExit(2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
