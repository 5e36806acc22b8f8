"""
The ``predictor`` node: tracked objects in, ReCoG predictions out (docs/interface.md).

This module only wires: parameters, subscriptions, publishers and timers. Three threads, so that
a long tick never starves the input:

- the executor's thread runs the subscriptions (each message converted by ``msg_adapters`` and
  queued), the ROS-clock timer (a tick request; a request while a tick still runs is counted as
  skipped) and a steady 1 Hz timer publishing ``/diagnostics`` (``diagnostics``), also without
  ``/clock``;
- the tick worker (``tick_loop``) drains the queue into the core (``predictor.core.Predictor``,
  started by ``predictor.factory``), predicts the newest complete update and publishes it once;
- a map worker (``map_worker``) converts an OccupancyGrid off the tick path.

A bad message is logged (throttled, naming the object and field) and counted, and dropped; every
other object is still served.
"""
from __future__ import annotations

from collections import deque
import os
import signal
import sys
import threading

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import AdapterError
from msg_adapters.diagnostics import ERROR, status_array
from msg_adapters.odometry import odometry_cdr_to_state
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from visualization_msgs.msg import MarkerArray

from .descriptors import descriptor
from .diagnostics import DIAGNOSTIC_NAME, DIAGNOSTICS_PERIOD_S, NodeHealth
from .map_worker import MapWorker
from .outputs import INPUTS, LATCHED, Outputs
from .process import make_executor, tune_allocator
from .startup import log_startup, map_file_raster
from .tick_loop import TickLoop
from ..common.errors import RecogError
from ..live.node_side import LiveAdaptation
from ..live.resume import check_folder
from ..predictor import parameters
from ..predictor.factory import start_predictor
from ..predictor.input_clock import InputClock
from ..predictor.result import TickResult

TOPIC_OBJECTS, TOPIC_MARKERS, TOPIC_MAP = "/tracking/objects", "/tracking/markers", "/map"


class PredictorNode(Node):
    def __init__(self, start_worker: bool = True):
        """
        Declare the parameters, load the model, and start the timers and workers.

        ``start_worker`` False leaves the tick to the caller (:meth:`step`): the tests drive
        the node's real callbacks one by one that way.
        """
        super().__init__("predictor")
        self.settings = self._declare_parameters()
        self.frame = self.settings.map_frame
        self.input_clock = InputClock()
        raster = map_file_raster(self.settings.map_file)
        checkpoint = self.settings.checkpoint or None
        startup = start_predictor(self.settings, raster, clock=self.input_clock)
        self.core, self.models = startup.predictor, startup.models
        log_startup(self.get_logger(), startup, checkpoint, raster, self.core.status())
        self.health = NodeHealth()
        self.fatal: str | None = None  # why the node cannot go on; main() exits non-zero
        log = self.get_logger()
        self.maps = MapWorker(self.core, self.settings, self.frame, log,
                              "map_file" if raster is not None else "none",
                              lambda error: self.health.worker_failed("map", error, log))
        self._inbox: deque = deque()
        self.loop = TickLoop(self.core, self.input_clock, self.health, self._inbox, log,
                             self.frame, self.clock_ns,
                             lambda: self.get_parameter("use_sim_time").value, self._publish,
                             1.0 / self.settings.rate_hz, self._on_fatal)
        self._connect()
        self.adaptation = LiveAdaptation(
            self.core, self.models, self.settings, log,
            lambda error: self.health.worker_failed("adaptation", error, log))
        self.input_clock.start()  # the input's age counts from here
        if start_worker:
            self.loop.start()
        if self.settings.adaptation:
            self.adaptation.start_or_freeze()

    def _declare_parameters(self) -> parameters.Settings:
        """Declare every parameter of the table and return their values as given at start-up."""
        # registered first, so values given at start-up (--params-file, -p) are validated too
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        for spec in parameters.PARAMETERS:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        return parameters.Settings(**{spec.name: self.get_parameter(spec.name).value
                                      for spec in parameters.PARAMETERS})

    def _connect(self) -> None:
        """Make the subscriptions, publishers and timers of docs/interface.md."""
        for msg_type, topic, callback, qos, raw in (
                (Odometry, TOPIC_OBJECTS, self._on_odometry, INPUTS, True),
                (MarkerArray, TOPIC_MARKERS, self._on_markers, INPUTS, False),
                (OccupancyGrid, TOPIC_MAP, self._on_map, LATCHED, False)):
            def on_incompatible(event, topic=topic):
                self._on_incompatible_qos(topic, event)
            events = SubscriptionEventCallbacks(incompatible_qos=on_incompatible)
            self.create_subscription(msg_type, topic, callback, qos, event_callbacks=events,
                                     raw=raw)
        self.outputs = Outputs(self, self.settings, self.health, self.frame)
        self.timer = self.create_timer(self.loop.period_s, self.loop.request)
        self.diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_diagnostics,
                                                   clock=Clock(clock_type=ClockType.STEADY_TIME))

    # ---------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate (the parameter table's checks, and those against the checkpoint)."""
        core = getattr(self, "core", None)
        for param in params:
            if param.name not in parameters.BY_NAME:
                continue  # use_sim_time and others belong to rclpy
            try:
                value = parameters.check(param.name, param.value)
                if core is not None:
                    parameters.check_against_model(param.name, value, self.models.config)
                if core is not None and param.name == "adaptation" and value:  # run time
                    check_folder(self.get_parameter("adaptation_dir").value)
            except (ValueError, RecogError) as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params) -> None:
        """Apply accepted changes to the core (rclpy calls this once they are set)."""
        core = getattr(self, "core", None)
        if core is None:  # start-up: the core is built from the declared values
            return
        for param in params:
            spec = parameters.BY_NAME.get(param.name)
            if spec is not None and not spec.read_only:
                core.set_parameter(param.name, param.value)
            if param.name == "adaptation" and hasattr(self, "adaptation"):
                self.adaptation.frozen_because = None  # asked for anew: checked on set
                (self.adaptation.start if param.value else self.adaptation.stop)()

    # ---------------------------------------------------------------- inputs (executor thread)
    def clock_ns(self) -> int | None:
        """Read the node clock (sim time with use_sim_time); None while it does not run yet."""
        now = self.get_clock().now().nanoseconds
        return now or None

    def _received(self) -> tuple[float, int | None]:
        """
        Note an input's arrival: (steady time, node clock).

        Stamps are judged against these, not against the time a busy tick gets to them.
        """
        return self.input_clock.arrived(), self.clock_ns()

    def _on_odometry(self, raw: bytes) -> None:
        """One Odometry, as CDR bytes (a raw subscription: see odometry_cdr_to_state)."""
        received = self._received()
        try:
            state = odometry_cdr_to_state(raw, self.frame)
        except AdapterError as error:
            self.loop.reject(error.label, "malformed", error)
            return
        self._inbox.append((state, received))

    def _on_markers(self, msg: MarkerArray) -> None:
        # converted by the tick loop: the velocity estimate reads the history
        self._inbox.append((msg, self._received()))

    def _on_map(self, msg: OccupancyGrid) -> None:
        self.maps.submit(msg)

    def _on_incompatible_qos(self, topic: str, event) -> None:
        policy = getattr(event.last_policy_kind, "name", str(event.last_policy_kind))
        self.health.incompatible_qos[topic] = policy
        self.get_logger().error(f"{topic}: a publisher's QoS is incompatible with this "
                                f"subscription ({policy}); its messages never arrive",
                                throttle_duration_sec=5.0)

    # ---------------------------------------------------------------- outputs
    def step(self) -> TickResult | None:
        """Drain the queued inputs, predict the newest complete update and publish it once."""
        return self.loop.step()

    def _publish(self, result: TickResult, started: float) -> None:
        self.outputs.publish(result, started)

    def status(self) -> tuple[bytes, str, dict]:
        """(level, message, values) of ``/diagnostics`` (``diagnostics.NodeHealth.status``)."""
        return self.health.status(self.core.status(), self.settings, self.input_clock, self.maps,
                                  self.clock_ns() is not None, len(self._inbox),
                                  self.adaptation)

    def _on_fatal(self, reason: str) -> None:
        """Note that a worker cannot go on: say so, and let ``main`` end the process non-zero."""
        if self.fatal is None:
            self.fatal = reason
            self.get_logger().fatal(f"cannot go on, exiting for a restart: {reason}")

    def publish_diagnostics(self) -> DiagnosticArray | None:
        """Publish ``/diagnostics``; a failure to make it is itself reported there, as ERROR."""
        try:
            level, message, values = self.status()
            self.health.worker_ok("diagnostics")
        except Exception as error:
            self.health.worker_failed("diagnostics", error, self.get_logger())
            level, message, values = ERROR, f"diagnostics failed: {error!r}"[:400], {}
        last = self.health.last_result
        stamp = self.clock_ns() or (last.stamp_ns if last else 0)
        msg = status_array(stamp, DIAGNOSTIC_NAME, level, message, values)
        self.outputs.diagnostics.publish(msg)
        return msg

    def destroy_node(self) -> None:
        loop = getattr(self, "loop", None)
        if loop is not None:
            loop.stop(timeout_s=1.5)
            self.maps.close()
        adaptation = getattr(self, "adaptation", None)
        if adaptation is not None:
            adaptation.stop(timeout_s=0.5)  # a round in progress is dropped: nothing accepted is
        core = getattr(self, "core", None)
        if core is not None:
            core.close()
        super().destroy_node()


def main(args=None) -> None:
    """
    Run the node until SIGINT / SIGTERM, or until a worker cannot go on (exit status 1).

    The signals only set a flag: the tick and map threads are stopped before the ROS context
    goes down, so no thread publishes into a closed context and the exit is clean (status 0).
    Start-up errors (a bad parameter or checkpoint) are one line and exit status 2. Once the
    node is down and the output flushed, the process ends at once: the interpreter's own
    teardown of torch, Numba and rclpy would add about a second that a supervisor's stop timeout
    should not have to wait for.
    """
    status = 0
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    node = None
    try:
        allocator = tune_allocator()
        node = PredictorNode()
        node.get_logger().info(allocator)
        executor = make_executor()
        executor.add_node(node)
        node.get_logger().info(f"executor: {type(executor).__name__}")
        while not stop.is_set() and node.fatal is None and rclpy.ok():
            try:  # a timeout, so that the stop flag is seen
                executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                break
            except Exception as error:  # a callback's fault: counted, the node goes on
                node.health.worker_failed("executor", error, node.get_logger())
    except (RecogError, ParameterException) as error:
        print(f"predictor: error: {error}", file=sys.stderr)
        status = 2
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if node is not None and node.fatal is not None:
        status = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    main()
