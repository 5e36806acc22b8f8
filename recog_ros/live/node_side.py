"""
The node's side of live adaptation: one site at a time, its worker fed, what it accepts taken in.

The worker (``learning.live``, started by module path through
``live.protocol.start_worker``) runs in a process of its own, at the lowest priority
with one thread of arithmetic, so a tick never waits on it; this module imports none of the
training code. The core puts every accepted observation on a queue (``record_observations``);
every second this module's thread drains it and sends the rows to the worker.

A site is the map the node predicts with (``live.sites``): with a map, the main model adapts in
that map's folder; without one, the no-map model in ``no_map``. Entering a site (at start, or
when a map arrives or changes) resumes that site's model if it fits the configured checkpoint
(``model.fit.SITE_MODEL``); a site with none of its own starts from the prior of the other sites
the folder holds (``priors.prior_sources``: the one kept for exactly those sources, or the
worker builds it first, ``learning.prior``), else from the configured checkpoint itself; a
site's models never follow the node to another map. An accepted checkpoint is loaded and
prepared on this module's thread (``TickModels.prepare``) and swapped in with one assignment.
A worker that dies is reported in diagnostics and restarted after ``RESTART_S``; the node
predicts on with the live model meanwhile.
"""
from __future__ import annotations

from pathlib import Path
import queue
import threading
import time

import numpy as np

from . import protocol
from .priors import Priors
from .protocol import observation_rows
from .report import Reporting
from .resume import check_folder, SiteEntering
from .sites import adaptation_root, SiteFolder
from ..common.errors import RecogError
from ..model.checkpoint import load_checkpoint, packaged_no_map, resolve

SEND_EVERY_S = 1.0
RESTART_S = 10.0


def drain(observations: queue.SimpleQueue) -> list:
    """Take everything on the queue now (what the ticks put there until this moment)."""
    taken = []
    while True:
        try:
            taken.append(observations.get_nowait())
        except queue.Empty:
            return taken


class LiveAdaptation(Reporting, SiteEntering):
    """Starts, feeds, watches and stops the adaptation worker of the current site."""

    def __init__(self, core, models, settings, logger, on_failure=lambda error: None):
        """``core`` records the observations; ``models`` (``TickModels``) takes the swaps."""
        self.core = core
        self.models = models
        self.device = settings.device
        self.logger = logger
        self.on_failure = on_failure  # the node's supervision: logged once, counted
        self.root = adaptation_root(settings.adaptation_dir)
        no_map = settings.no_map_checkpoint
        self.base = {"main": str(resolve(settings.checkpoint or None)),
                     "no_map": str(resolve(no_map or packaged_no_map(models.config.modes)))
                     if no_map != "none" else None}
        self.common = {"cap_bytes": int(settings.adaptation_memory_mb) << 20,
                       "disk_bytes": int(settings.adaptation_disk_mb) << 20,
                       "margin": float(settings.adaptation_margin),
                       "reference_share": float(settings.adaptation_reference_share),
                       "rounds": {"min_samples": int(settings.adaptation_min_samples),
                                  "growth": float(settings.adaptation_round_growth),
                                  "passes": float(settings.adaptation_round_passes)}}
        self.setup: dict = {}
        self.site: str | None = None
        self.role = "main"
        self.process = None
        self._inbox = self._outbox = None
        self._ids: dict[str, int] = {}
        self._raster = None
        self._observations: queue.SimpleQueue = queue.SimpleQueue()
        self._resets = core.history_resets  # resets seen (a bag loop, a new clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.worker_status: dict = {}
        self.swaps = self.deaths = 0
        self.last_death: str | None = None
        self._died_at: float | None = None
        self.last_swap: dict | None = None
        self._replaced_live: str | None = None  # what the last swap replaced (a rollback's)
        self._rollbacks = 0  # the core's rollbacks seen
        self.prior: dict | None = None  # the summary of the prior the site started from
        self.start_path: str | None = None  # the checkpoint the site started from
        self._start_rollbacks = 0  # the core's rollbacks to the start seen
        self.frozen_because: str | None = None  # why a node asked to learn does not

    # ------------------------------------------------------------ life cycle
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Enter the current site and start its worker; RecogError if the folder is unwritable."""
        if self.running:
            return
        check_folder(str(self.root))
        self._stop.clear()
        self._observations = queue.SimpleQueue()
        self.core.record_observations(self._observations)
        self._enter(*self._current_site())
        self._spawn()
        self._thread = threading.Thread(target=self._work, name="recog_adaptation", daemon=True)
        self._thread.start()

    def start_or_freeze(self) -> None:
        """
        Start learning (on by default); where the folder cannot be written, say so once, freeze.

        A node that merely cannot learn (a read-only home, a full disk) still predicts: with the
        configured model, and ``/diagnostics`` says why it does not learn.
        """
        try:
            self.start()
        except RecogError as error:
            self.frozen_because = str(error)
            self.logger.warning(f"{error}: not learning; the node serves the configured model "
                                "frozen")

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the worker (the live model stays); what it accepted is on disk already."""
        self._stop.set()
        self.core.record_observations(None)
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        self._end_process(timeout_s)

    def _spawn(self) -> None:
        self.process, self._inbox, self._outbox = protocol.start_worker(self.setup)
        if self._raster is not None:
            self._inbox.put(protocol.Raster(self._raster))
        self.logger.info(f"adaptation: worker started (pid {self.process.pid}) at site "
                         f"{self.site}, accepted models go to {self.root / self.site}")

    def _end_process(self, timeout_s: float) -> None:
        process = self.process
        if process is None:
            return
        if process.is_alive():
            try:
                self._inbox.put(protocol.Stop())
            except (ValueError, OSError):
                pass
            process.join(timeout=timeout_s)
            if process.is_alive():
                process.terminate()
                process.join(timeout=timeout_s)
        self._close_channels()
        self.process = None

    def _close_channels(self) -> None:
        for channel in (self._inbox, self._outbox):
            # what an ended worker did not read (a map raster) must not hold this process's
            # exit: the queue's feeder thread would wait on the pipe for ever
            if channel is not None:
                channel.cancel_join_thread()
                channel.close()

    def _follow_site(self) -> None:
        """Move to another site when the map changed: the worker starts again there."""
        site, role, raster = self._current_site()
        if site == self.site:
            return
        self._end_process(2.0)
        drain(self._observations)  # rows of the other site
        self._ids = {}
        self._enter(site, role, raster)
        self._spawn()

    # ------------------------------------------------------------ the thread
    def _work(self) -> None:
        sent_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self._follow_site()
                self._follow_rollbacks()
                self._receive(timeout_s=0.2)
                if time.monotonic() - sent_at >= SEND_EVERY_S:
                    sent_at = time.monotonic()
                    self._send()
                self._watch()
            except Exception as error:  # supervised: that second's rows are lost, counted
                self.on_failure(error)
                time.sleep(0.2)

    def _send(self) -> None:
        """Send what the ticks recorded since the last call (nothing across a history reset)."""
        taken = drain(self._observations)
        alive = self.process is not None and self.process.is_alive()
        if self.core.history_resets != self._resets:
            # the time base changed: these rows mix both, and the recorder must start again
            # (the samples it made are kept)
            self._resets = self.core.history_resets
            self._ids = {}
            if alive:
                self._inbox.put(protocol.Reset())
            return
        if taken and alive:
            self._inbox.put(protocol.Rows(self.rows(taken)))

    def rows(self, observations: list) -> np.ndarray:
        """Make worker rows of observations (``protocol.observation_rows``)."""
        return observation_rows(observations, self._ids)

    def _receive(self, timeout_s: float) -> None:
        try:
            message = self._outbox.get(timeout=timeout_s)
        except (queue.Empty, OSError, ValueError, EOFError, AttributeError):
            return
        if isinstance(message, protocol.Status):
            self.worker_status = message.values
        elif isinstance(message, protocol.Accepted):
            self._swap_in(message.path, message.summary)

    def _swap_in(self, path: str, summary: dict) -> None:
        try:
            model, _ = load_checkpoint(path, self.device)
            runner = self.models.prepare(model, self.role)
        except Exception as error:  # a bad file never goes live
            self.logger.error(f"adaptation: accepted model {path} not taken: {error}")
            return
        prior = summary.get("kind") == "prior"  # the site's start from now on, once kept
        self.models.swap(runner, self.role, start=prior)  # watched: one worse is undone
        self.swaps += 1
        self.last_swap = summary
        self._replaced_live, self.setup["live"] = self.setup.get("live"), path
        what = path
        if prior:
            self.start_path, self.prior, self.setup["prior_sources"] = path, summary, []
            what = f"the prior of {len(summary['sources'])} other sites {path}"
        self.logger.info(
            f"adaptation: swapped in {what} (validation ADE "
            f"{summary['validation_ade_before_m']:.3f} -> {summary['validation_ade_after_m']:.3f}"
            f" m on {summary['validation_samples']} samples)")

    def _follow_rollbacks(self) -> None:
        """When the core undid a swap: set the model aside and take the worker back with it."""
        status = self.core.status()
        if status.rollbacks == self._rollbacks:
            return
        self._rollbacks = status.rollbacks
        self.logger.warning(f"adaptation: {status.last_rollback}")
        to_start = status.start_rollbacks != self._start_rollbacks
        self._start_rollbacks = status.start_rollbacks
        back = self.start_path if to_start else self._replaced_live
        if back is None:
            return
        rolled = Path(self.setup["live"])
        if self.root in rolled.parents:  # set aside where it was kept (never a checkpoint given)
            SiteFolder(self.root, self.site).roll_back(rolled)
        if rolled.parent == Priors(self.root).path:
            self.prior = None  # the prior proved worse here: the site goes on without it
            if str(rolled) == self.start_path:
                self.start_path = back
        self.setup["live"], self._replaced_live = back, None
        if self.process is not None and self.process.is_alive():
            self._inbox.put(protocol.RolledBack(self.setup["live"]))

    def _watch(self) -> None:
        process = self.process
        if process is not None and not process.is_alive():
            self.deaths += 1
            self.last_death = f"exit code {process.exitcode}"
            self._died_at = time.monotonic()
            self.process = None
            self._close_channels()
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
