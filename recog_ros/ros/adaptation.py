"""
The node's side of live adaptation: feeds the worker process, takes in what it accepts.

The worker (``learning.live.worker_main``) runs in a process of its own (``start_worker``),
at the lowest priority with one thread of arithmetic, so a
tick never waits on it. Every second the accepted observations the core recorded go to it as
rows. An accepted checkpoint is loaded and prepared on this module's thread and swapped in with
one assignment (``Predictor.swap_runner``). A worker that dies is reported in diagnostics and
restarted after ``RESTART_S``; the node predicts on with the live model meanwhile.
"""
from __future__ import annotations

from pathlib import Path
import queue
import threading
import time

import numpy as np

from ..common.errors import RecogError
from ..learning.adaptation import writable_folder
from ..learning.live import agent_index, MODEL_FILE, ROW_FIELDS, start_worker
from ..model.checkpoint import load_checkpoint, PACKAGED

SEND_EVERY_S = 1.0
RESTART_S = 10.0


def adapted_checkpoint(folder: str) -> Path | None:
    """Return the site model a previous run accepted in ``folder``, if there is one."""
    path = Path(folder).expanduser() / MODEL_FILE
    return path if path.is_file() else None


def check_folder(folder: str) -> Path:
    """Return the adaptation folder, made if need be; RecogError (one line) if it is unwritable."""
    return writable_folder(Path(folder).expanduser(), f"adaptation_dir {folder}")


def resume_adapted(adapted: Path, checkpoint: str | None, device: str = "cpu"):
    """
    (model, None) of the site model to start from, or (None, why not) where it does not fit.

    It fits when it is the configured checkpoint's variant with its Th, Tf and number of modes (a
    site model of another checkpoint, or a file that does not load, is left where it is and
    named).
    """
    try:
        model, _ = load_checkpoint(adapted, device)
        configured, _ = load_checkpoint(checkpoint, device)
    except RecogError as error:
        return None, f"adaptation: not resuming from {adapted}: {error}"
    a, c = model.config, configured.config
    if (a.variant, a.th, a.tf, a.modes) != (c.variant, c.th, c.tf, c.modes):
        return None, (f"adaptation: not resuming from {adapted}: it is {a.variant} Th={a.th} "
                      f"Tf={a.tf} K={a.modes}, the checkpoint {c.variant} Th={c.th} Tf={c.tf} "
                      f"K={c.modes}")
    return model, None


class LiveAdaptation:
    """Starts, feeds, watches and stops the adaptation worker (see the module)."""

    def __init__(self, core, settings, live_checkpoint: str | None, logger,
                 on_failure=lambda error: None, site: str = ""):
        self.core = core
        self.logger = logger
        self.on_failure = on_failure  # the node's supervision: logged once, counted
        self.folder = Path(settings.adaptation_dir).expanduser()
        self.setup = {"live": str(live_checkpoint or PACKAGED), "folder": str(self.folder),
                      "cap_bytes": int(settings.adaptation_memory_mb) << 20,
                      "margin": float(settings.adaptation_margin), "site": site}
        self.process = None
        self._inbox = self._outbox = None
        self._ids: dict[str, int] = {}
        self._raster = None
        self._pending: list = []
        self._resets = core.resets  # the core's history resets seen (a bag loop, a new clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.worker_status: dict = {}
        self.swaps = 0
        self.deaths = 0
        self.last_death: str | None = None
        self._died_at: float | None = None
        self.last_swap: dict | None = None

    # ------------------------------------------------------------ life cycle
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Start the worker; RecogError if ``adaptation_dir`` cannot be written."""
        if self.running:
            return
        check_folder(str(self.folder))
        self._stop.clear()
        self.core.recorded = []
        self._spawn()
        self._thread = threading.Thread(target=self._work, name="recog_adaptation", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the worker (the live model stays); what it accepted is on disk already."""
        self._stop.set()
        self.core.recorded = None
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        self._end_process(timeout_s)

    def _spawn(self) -> None:
        self.process, self._inbox, self._outbox = start_worker(self.setup)
        if self._raster is not None:
            self._inbox.put(("raster", self._raster))
        self.logger.info(f"adaptation: worker started (pid {self.process.pid}), from "
                         f"{self.setup['live']}, accepted models go to {self.folder}")

    def _end_process(self, timeout_s: float) -> None:
        process = self.process
        if process is None:
            return
        if process.is_alive():
            try:
                self._inbox.put(("stop", None))
            except (ValueError, OSError):
                pass
            process.join(timeout=timeout_s)
            if process.is_alive():
                process.terminate()
                process.join(timeout=timeout_s)
        self.process = None

    def set_raster(self, raster) -> None:
        """Give the worker the site's map (GH samples are cut from it)."""
        self._raster = raster
        if self.process is not None and self.process.is_alive():
            self._inbox.put(("raster", raster))

    # ------------------------------------------------------------ the thread
    def _work(self) -> None:
        sent_at = time.monotonic()
        while not self._stop.is_set():
            try:
                if self.core.raster is not None and self.core.raster is not self._raster:
                    self.set_raster(self.core.raster)  # a map arrived or changed
                self._receive(timeout_s=0.2)
                if time.monotonic() - sent_at >= SEND_EVERY_S:
                    sent_at = time.monotonic()
                    self._send()
                self._watch()
            except Exception as error:  # supervised: that second's rows are lost, counted
                self.on_failure(error)
                time.sleep(0.2)

    def _send(self) -> None:
        # the list the core fills is swapped for a fresh one; the one taken a second ago is
        # sent now, when no tick can still be appending to it
        taken, self._pending = self._pending, self.core.recorded
        self.core.recorded = []
        alive = self.process is not None and self.process.is_alive()
        if self.core.resets != self._resets:
            # the time base changed: the rows of the last seconds mix both, and the recorder
            # must start again (the samples it made are kept)
            self._resets = self.core.resets
            self._pending, self._ids = [], {}
            if alive:
                self._inbox.put(("reset", None))
            return
        if not taken or not alive:
            return
        self._inbox.put(("rows", self.rows(taken)))

    def rows(self, observations: list) -> np.ndarray:
        """Turn observation tuples into worker rows of ``ROW_FIELDS`` (labels become integers)."""
        ids = self._ids
        out = np.empty((len(observations), len(ROW_FIELDS)), np.float64)
        for i, (label, agent, stamp_ns, x, y, vx, vy, yaw) in enumerate(observations):
            track = ids.setdefault(label, len(ids))
            out[i] = (round(stamp_ns / 1e8), track, agent_index(agent), x, y, vx, vy, yaw)
        return out

    def _receive(self, timeout_s: float) -> None:
        try:
            message = self._outbox.get(timeout=timeout_s)
        except (queue.Empty, OSError, ValueError, EOFError):
            return
        if message[0] == "status":
            self.worker_status = message[1]
        elif message[0] == "accepted":
            self._swap_in(message[1], message[2])

    def _swap_in(self, path: str, summary: dict) -> None:
        try:
            model, _ = load_checkpoint(path, self.core.settings.device)
            runner = self.core.prepare_runner(model)
        except Exception as error:  # a bad file never goes live
            self.logger.error(f"adaptation: accepted model {path} not taken: {error}")
            return
        self.core.swap_runner(runner)
        self.swaps += 1
        self.last_swap = summary
        self.setup["live"] = path  # a restarted worker goes on from it
        self.logger.info(
            f"adaptation: swapped in {path} (validation ADE "
            f"{summary['validation_ade_before_m']:.3f} -> {summary['validation_ade_after_m']:.3f}"
            f" m on {summary['validation_samples']} samples)")

    def _watch(self) -> None:
        process = self.process
        if process is not None and not process.is_alive():
            self.deaths += 1
            self.last_death = f"exit code {process.exitcode}"
            self._died_at = time.monotonic()
            self.process = None
            self.logger.error(f"adaptation: worker process died ({self.last_death}); the node "
                              f"predicts on with the live model, restart in {RESTART_S:g} s")
        if self.process is None and self._died_at is not None \
                and time.monotonic() - self._died_at >= RESTART_S:
            self._died_at = None
            self._spawn()

    # ------------------------------------------------------------ diagnostics
    def problem(self) -> str | None:
        """Return a line for diagnostics while the worker is down, else None."""
        if self.running and self.process is None:
            return f"adaptation worker died ({self.last_death}), restarting"
        return None

    def values(self) -> dict:
        status = self.worker_status
        swap = self.last_swap or {}
        return {"adaptation": "on" if self.running else "off",
                "adaptation_worker": ("running" if self.process is not None else "down")
                if self.running else "stopped",
                "adaptation_worker_deaths": self.deaths,
                "adaptation_state": status.get("state", ""),
                "adaptation_samples": status.get("samples", 0),
                "adaptation_evicted": status.get("evicted", 0),
                "adaptation_rounds": status.get("rounds", 0),
                "adaptation_last_live_ade_m": status.get("last_live_ade_m") or "",
                "adaptation_last_candidate_ade_m": status.get("last_candidate_ade_m") or "",
                "adaptation_swaps": self.swaps,
                "adaptation_live_model": self.setup["live"],
                "adaptation_swap_validation_ade_m": (
                    f"{swap['validation_ade_before_m']:.3f} -> "
                    f"{swap['validation_ade_after_m']:.3f}" if swap else "")}
