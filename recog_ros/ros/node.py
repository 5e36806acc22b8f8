"""
The ``predictor`` node: tracked objects in, ReCoG predictions out (docs/interface.md).

Inputs and outputs are translated by ``msg_adapters``; the tick itself is
:class:`predictor.core.Predictor`; the parameters come from ``predictor.parameters``. A bad
message is logged (throttled, naming the object and field) and dropped; every other object is
still served. Outputs are reliable; a prediction is published every tick, also empty.
"""
from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import AdapterError, occupancy_grid_to_raster, odometry_to_state
from msg_adapters.diagnostics import ERROR, OK, status_array, WARN
from msg_adapters.markers import marker_array_to_states, predictions_to_markers
from msg_adapters.trajectory import encode_predictions_cdr
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from .process import tune_allocator
from ..common.errors import RecogError
from ..model.checkpoint import load_checkpoint
from ..predictor import parameters
from ..predictor.core import Predictor, TickResult
from ..predictor.runtime import configure_inference_threads

DIAGNOSTIC_NAME = "recog_ros/predictor"
INPUT_QUEUE_DEPTH = 2000


def descriptor(spec: parameters.Parameter) -> ParameterDescriptor:
    """Build the ROS descriptor of one row of the parameter table."""
    text = spec.description + (f" ({' | '.join(spec.choices)})" if spec.choices else "")
    d = ParameterDescriptor(description=text, read_only=spec.read_only)
    if spec.kind is float:
        # an integer (-p rate_hz:=10) is a float; the on-set check converts
        d.dynamic_typing = True
        if spec.range:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                         to_value=float(spec.range[1]))]
    elif spec.kind is int and spec.range:
        d.integer_range = [IntegerRange(from_value=spec.range[0], to_value=spec.range[1], step=1)]
    return d


class PredictorNode(Node):
    def __init__(self):
        super().__init__("predictor")
        # registered first, so values given at start-up (--params-file, -p) are validated too
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        for spec in parameters.PARAMETERS:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        settings = parameters.Settings(**{spec.name: self.get_parameter(spec.name).value
                                          for spec in parameters.PARAMETERS})
        model, _ = load_checkpoint(settings.checkpoint or None, settings.device)
        if settings.min_history_steps > model.config.th:
            raise RecogError(f"parameter min_history_steps is {settings.min_history_steps}, more "
                             f"than the checkpoint's Th = {model.config.th}: every target would "
                             "get the fallback")
        self.frame = settings.map_frame
        raster = None
        if settings.map_file:
            from ..data.interaction import read_lanelet_map
            from ..data.raster import MapRaster
            raster = MapRaster.from_lanelet_map(read_lanelet_map(settings.map_file))
        threads, threads_line = (configure_inference_threads(settings.inference_threads)
                                 if settings.device == "cpu"
                                 else (1, "inference: one forward pass per tick on cuda"))
        self.core = Predictor(model, raster, settings, threads=threads)
        self.core.warm_up()  # the first forward pass allocates; keep that out of the first tick
        self.get_logger().info(f"{self.core.describe()}; from "
                               f"{settings.checkpoint or 'the packaged checkpoint'}; "
                               f"map: {'map_file' if raster else 'waiting for /map'}")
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
                             durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST)
        outputs = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST)
        self.create_subscription(Odometry, "/tracking/objects", self._on_odometry, inputs)
        self.create_subscription(MarkerArray, "/tracking/markers", self._on_markers, inputs)
        self.create_subscription(OccupancyGrid, "/map", self._on_map, latched)
        self.pub_predictions = self.create_publisher(MultiDOFJointTrajectory, "~/predictions",
                                                     outputs)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", outputs)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", outputs)
        self.pub_time = self.create_publisher(Float64, "~/debug/processing_time_ms", outputs)
        self.timer = self.create_timer(1.0 / settings.rate_hz, self._on_tick)
        self._period_ms = 1000.0 / settings.rate_hz

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate (the parameter table's check, and Th for min_history_steps); change nothing."""
        core = getattr(self, "core", None)
        for param in params:
            if param.name not in parameters.BY_NAME:
                continue  # use_sim_time and others belong to rclpy
            try:
                value = parameters.check(param.name, param.value)
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
            if param.name == "min_history_steps" and core is not None and value > core.config.th:
                return SetParametersResult(successful=False, reason=(
                    f"min_history_steps {value} is more than the checkpoint's Th = "
                    f"{core.config.th}"))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params) -> None:
        """Apply accepted changes to the core (rclpy calls this once they are set)."""
        core = getattr(self, "core", None)
        if core is None:  # start-up: the core is built from the declared values
            return
        for param in params:
            spec = parameters.BY_NAME.get(param.name)
            if spec is not None and not spec.read_only:
                core.update(param.name, param.value)

    # ---------------------------------------------------------------- inputs
    def _reject(self, error: Exception) -> None:
        self._rejected += 1
        self.get_logger().warning(f"dropped input: {error}", throttle_duration_sec=2.0)

    def _store(self, state) -> None:
        try:
            outcome = self.core.observe(state.label, state.agent_type, state.stamp_ns, state.x,
                                        state.y, state.vx, state.vy, state.yaw)
        except OverflowError as error:
            self._reject(error)
            return
        if outcome == "reset":
            self.get_logger().warning("input stamps jumped back by more than 1 s (bag looped or "
                                      "/clock reset): cleared all history")
        elif outcome == "out_of_order":
            self._reject(AdapterError(f"object {state.label!r}: stamp {state.stamp_ns} ns is "
                                      "older than its newest observation"))
        self._last_input_wall = time.monotonic()

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            state = odometry_to_state(msg, self.frame)
        except AdapterError as error:
            self._reject(error)
            return
        self._store(state)

    def _on_markers(self, msg: MarkerArray) -> None:
        states, errors = marker_array_to_states(msg, self.core.buffers.last_observation,
                                                self.frame)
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
        self.get_logger().info(f"map received: {msg.info.width} x {msg.info.height} cells at "
                               f"{msg.info.resolution:.2f} m")

    def destroy_node(self) -> None:
        core = getattr(self, "core", None)
        if core is not None:
            core.close()
        super().destroy_node()

    # ---------------------------------------------------------------- tick
    def _on_tick(self) -> None:
        started = time.perf_counter()
        no_map = self.core.raster is None and self.core.config.variant == "GH"
        if no_map and not self._warned_no_map:
            self.get_logger().warning("no map yet (neither /map nor map_file): predicting with an "
                                      "empty map node")
            self._warned_no_map = True
        try:
            result = self.core.tick()
        except Exception as error:  # a tick must never take the node down
            self.get_logger().error(f"tick failed, publishing no targets: {error!r}",
                                    throttle_duration_sec=2.0)
            result = None
        stamp_ns = (result.stamp_ns if result is not None and result.stamp_ns
                    else self.get_clock().now().nanoseconds)
        self.pub_predictions.publish(self._trajectory(result, stamp_ns))
        # visual only: skip when unwatched
        if result is not None and self.pub_markers.get_subscription_count():
            self.pub_markers.publish(predictions_to_markers(stamp_ns, self.frame, result.labels,
                                                            result.paths, result.fallback))
        elapsed_ms = (time.perf_counter() - started) * 1e3
        if elapsed_ms > self._period_ms:
            self._overruns += 1
        if self._last_input_wall is not None:
            self._last_latency_ms = (time.monotonic() - self._last_input_wall) * 1e3
        self._last_tick_ms = elapsed_ms
        self.pub_time.publish(Float64(data=elapsed_ms))
        self.pub_diagnostics.publish(self._diagnostics(result, stamp_ns))

    def _trajectory(self, result: TickResult | None, stamp_ns: int) -> bytes:
        """CDR bytes of the MultiDOFJointTrajectory (vectorised; see msg_adapters.trajectory)."""
        if result is None or not result.labels:
            return encode_predictions_cdr(stamp_ns, self.frame, [], None, None, None)
        return encode_predictions_cdr(stamp_ns, self.frame, result.labels, result.paths,
                                      result.yaws, result.velocities)

    def _diagnostics(self, result: TickResult | None, stamp_ns: int) -> DiagnosticArray:
        score = self.core.score
        ade, fde, n = score.model.summary()
        cv_ade, cv_fde, _ = score.constant_velocity.summary()
        total_ade, total_fde, total_n = score.model.cumulative()
        total_cv_ade, total_cv_fde, _ = score.constant_velocity.cumulative()
        level, message = (OK, "ok") if result is not None else (ERROR, "tick failed")
        if self._warned_no_map and self.core.raster is None:
            level, message = WARN, "no map: map node empty"
        values = {
            "tracks_held": 0 if result is None else result.tracks_held,
            "targets_predicted": 0 if result is None else len(result.labels),
            "fallbacks": 0 if result is None else int(result.fallback.sum()),
            "processing_time_ms": f"{self._last_tick_ms:.2f}",
            "input_to_output_latency_ms": f"{self._last_latency_ms:.2f}",
            "overruns": self._overruns, "rejected_inputs": self._rejected,
            "realized_ade_m": f"{ade:.3f}", "realized_fde_m": f"{fde:.3f}", "realized_samples": n,
            "realized_cv_ade_m": f"{cv_ade:.3f}", "realized_cv_fde_m": f"{cv_fde:.3f}",
            "cumulative_ade_m": f"{total_ade:.3f}", "cumulative_fde_m": f"{total_fde:.3f}",
            "cumulative_samples": total_n, "cumulative_cv_ade_m": f"{total_cv_ade:.3f}",
            "cumulative_cv_fde_m": f"{total_cv_fde:.3f}"}
        if result is not None:
            values.update({f"time_{k}": f"{v:.2f}" for k, v in result.timings_ms.items()})
        return status_array(stamp_ns, DIAGNOSTIC_NAME, level, message, values)


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        allocator = tune_allocator()
        node = PredictorNode()
        node.get_logger().info(allocator)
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
