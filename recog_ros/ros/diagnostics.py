"""
What the node reports on ``/diagnostics``: its counters, and the status they add up to.

:class:`NodeHealth` holds what the node's callbacks and tick loop count and note (ticks, the
last failure, incompatible QoS, ...); :meth:`NodeHealth.status` turns that, the predictor's
status snapshot (``predictor.status.PredictorStatus``) and the input clock's age of the newest
input into one level, one message and the key/value pairs of ``docs/interface.md``. The worst
condition decides the level, and every condition is named in the message, worst first.
"""
from __future__ import annotations

import math
import time
import traceback

from msg_adapters.diagnostics import ERROR, OK, WARN

from ..predictor.input_clock import InputClock
from ..predictor.result import REASONS, TickResult
from ..predictor.status import PredictorStatus

DIAGNOSTIC_NAME = "recog_ros/predictor"
DIAGNOSTICS_PERIOD_S = 1.0
#: the node's threads whose failures are counted (``NodeHealth.worker_failed``)
WORKERS = ("tick", "map", "diagnostics", "executor", "adaptation")


class NodeHealth:
    """The node's counters and notes for diagnostics (see the module)."""

    def __init__(self):
        self.stats = {"ticks": 0, "ticks_skipped": 0, "overruns": 0, "predictions": 0,
                      "failed_ticks": 0}
        self.last_tick_ms = 0.0
        self.last_latency_ms = math.nan
        self.last_result: TickResult | None = None
        self.last_failure: tuple[float, str] | None = None
        self.incompatible_qos: dict[str, str] = {}
        self.modes_message_bytes = 0                    # the last ~/predictions/modes message
        self.failures = dict.fromkeys(WORKERS, 0)      # per thread, in all
        self.in_a_row = dict.fromkeys(WORKERS, 0)      # per thread, since its last success
        self.last_worker_failure: dict[str, tuple[float, str]] = {}
        self._explained: set[tuple] = set()             # failures logged with their traceback

    def worker_failed(self, worker: str, error: BaseException, logger) -> int:
        """
        Count a failure of one of the node's threads; return how many came in a row.

        The first time a failure (its thread, type and text) is seen it is logged at ERROR with
        its traceback; repeats are logged throttled, without it. Diagnostics report it as an
        ERROR naming it while it is recent (``status``).
        """
        self.failures[worker] += 1
        self.in_a_row[worker] += 1
        text = repr(error)[:300]
        self.last_worker_failure[worker] = (time.monotonic(), text)
        signature = (worker, type(error).__name__, str(error)[:300])
        if signature not in self._explained:
            self._explained.add(signature)
            trace = "".join(traceback.format_exception(type(error), error, error.__traceback__))
            logger.error(f"{worker} thread: {text}; dropped that work, going on\n{trace}")
        else:
            logger.error(f"{worker} thread failed again ({self.failures[worker]} in all, "
                         f"{self.in_a_row[worker]} in a row): {text}", throttle_duration_sec=5.0)
        return self.in_a_row[worker]

    def worker_ok(self, worker: str) -> None:
        """Note a success of one of the node's threads (ends a run of failures)."""
        self.in_a_row[worker] = 0

    def failed(self, now_s: float, error: Exception) -> None:
        """Count a failed tick and keep it for the ERROR it raises for a while."""
        self.stats["failed_ticks"] += 1
        self.last_failure = (now_s, repr(error))

    def status(self, core: PredictorStatus, settings, clock: InputClock, maps,
               clock_running: bool, inbox: int, adaptation=None) -> tuple[bytes, str, dict]:
        """(level, message, values) of ``/diagnostics``: the worst condition wins the level."""
        now_s = time.monotonic()
        s = settings
        problems: list[tuple[bytes, str]] = []
        failure = self.last_failure
        if failure is not None and now_s - failure[0] <= 2 * DIAGNOSTICS_PERIOD_S:
            problems.append((ERROR, f"tick failed: {failure[1]}"))
        for worker, (when, text) in sorted(self.last_worker_failure.items()):
            row = self.in_a_row[worker]
            if now_s - when <= 2 * DIAGNOSTICS_PERIOD_S or row > 1:
                problems.append((ERROR, f"{worker} thread failed"
                                 + (f" {row} times in a row" if row > 1 else "") + f": {text}"))
        input_age = clock.input_age()
        held = core.tracks_held
        if clock.last_arrival_s is not None and held == 0 and input_age > s.history_timeout_s:
            problems.append((ERROR, f"every track timed out: no input for {input_age:.1f} s"))
        elif input_age > s.input_timeout_s:
            problems.append((WARN, f"no input for {input_age:.1f} s"))
        if not clock_running:
            problems.append((WARN, "waiting for /clock (use_sim_time is true)"))
        for topic, policy in sorted(self.incompatible_qos.items()):
            problems.append((WARN, f"incompatible QoS on {topic} ({policy})"))
        if maps.last_error is not None:
            problems.append((WARN, f"last /map rejected: {maps.last_error}"))
        if not core.has_map and core.variant == "GH":
            problems.append((WARN, f"no map: predicting with {core.active_variant}"
                             if core.no_map_model else "no map: map node empty"))
        if core.guard == "engaged":
            problems.append((WARN, "model guard: publishing constant velocity, "
                             + core.guard_description))
        if adaptation is not None and adaptation.problem():
            problems.append((WARN, adaptation.problem()))
        level = max((p[0] for p in problems), default=OK)
        message = "; ".join(text for _, text in sorted(problems, key=lambda p: -p[0][0])) or "ok"
        values = {"tracks_held": held, **self._result_values(),
                  "input_age_s": f"{input_age:.2f}",
                  "processing_time_ms": f"{self.last_tick_ms:.2f}",
                  "input_to_output_latency_ms": f"{self.last_latency_ms:.2f}",
                  "modes_message_bytes": self.modes_message_bytes,
                  **self.stats, "stalls": clock.stalls, "maps_rejected": maps.rejected,
                  **{f"{worker}_thread_failures": n for worker, n in self.failures.items()},
                  "updates_skipped": core.updates_skipped,
                  "late_observations": core.late_observations,
                  "input_queue": inbox, "history_resets": core.history_resets,
                  "rejected_inputs": core.rejected_inputs,
                  "rejected_detail": core.rejected_detail,
                  "unknown_agent_types": ", ".join(core.unknown_agent_types),
                  "map": maps.status, "model_variant": core.active_variant,
                  "engine": core.engine, "model_guard": core.guard,
                  "guard_switches": core.guard_switches, "swap_watch": core.swap_watch,
                  "swap_rollbacks": core.rollbacks,
                  "swap_start_rollbacks": core.start_rollbacks, "model_choice": core.choice,
                  "model_choice_switches": core.choice_switches,
                  "shadow_failures": core.shadow_failures, **core.scores}
        if adaptation is not None:
            values.update(adaptation.values())
        if self.last_result is not None:
            values.update({f"time_{k}": f"{v:.2f}"
                           for k, v in self.last_result.timings_ms.items()})
        return level, message, values

    def _result_values(self) -> dict:
        """Report what the last published update held: targets, fallbacks by reason, its stamp."""
        result = self.last_result
        reasons = (dict(zip(REASONS,
                            map(int, (result.reason[:, None] == range(len(REASONS))).sum(0))))
                   if result is not None and result.labels else {})
        return {
            "targets_predicted": 0 if result is None else len(result.labels),
            "fallbacks": 0 if result is None else int(result.fallback.sum()),
            **{f"fallback_{r}": reasons.get(r, 0) for r in REASONS[1:]},
            "fallback_objects": "" if result is None else ", ".join(
                label for label, f in zip(result.labels, result.fallback) if f)[:400],
            "prediction_stamp_s": "" if result is None else f"{result.stamp_ns / 1e9:.3f}"}
