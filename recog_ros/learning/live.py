"""
Live site adaptation: the samples a node's own traffic gives, and the process that learns them.

The node hands every accepted observation to the worker (:func:`worker_main`, a process of its
own at the lowest priority, one thread of arithmetic) as rows of
``live.protocol.ROW_FIELDS``; the messages both ways are that module's types.
``live_samples.SampleRecorder`` turns the rows into clean samples once a target's future has
been seen, with the code of ``recog dataset``: a recording streamed in gives the samples the
dataset builds from its file. :class:`SampleStore` keeps them within a memory cap, the oldest
evicted first; its newest slice in time validates.

A round fine-tunes a copy of the live model on the older samples and scores both on the newest
slice, which neither trained on. The candidate is accepted only when it is finite and better than
the live model by the margin (a K > 1 model on its modes' brier-minFDE, its most likely mode no
worse: :func:`accept_scores`); it is then written whole (``save_checkpoint``) to the adaptation
folder with a summary, and the node is told its path. The node loads and prepares it off the
tick and swaps it in between two ticks.
"""
from __future__ import annotations

from collections import Counter
import os
import queue
import signal
import threading
import time

import numpy as np

from .acceptance import validation_scores
from .adaptation import LEARNING_RATE
from .live_priors import PriorBuilding
from .live_samples import SampleRecorder, SampleStore
from .prior import fine_tune
from .reference import load_reference
from .rounds import Gate, REFERENCE_SHARE, Rounds, SAMPLE_EVERY_S
from .samples import SampleSet
from ..common.evidence import MARGIN
from ..live import protocol
from ..live.disk import enforce_disk_bound
from ..live.priors import Priors
from ..live.sites import SiteFolder

STRIDE_S = 1.0             # between anchor frames of the live samples
DISK_EVERY_S = 30.0        # how often the adaptation folder is held to its disk bound
# lone cars cruising on a straight road in every round's batches (``batches.make_batch``): a site
# whose cars slow before every entry must not teach that a lone car on an open road slows
CRUISE_SHARE = 0.05


def lowest_priority() -> str:
    """
    Put this process below every other: SCHED_IDLE where Linux has it, else nice 19.

    An idle-class thread runs only on a core nothing else wants, and is preempted at once when
    the node's tick wakes; a nice 19 one still takes its share of a busy core. Threads made
    afterwards (the inbox reader, torch's) inherit it. Returns which one was applied.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "SCHED_IDLE"
    except (AttributeError, OSError):
        pass
    try:
        os.nice(19)
        return "nice 19"
    except OSError:
        return "default"


def worker_main(inbox, outbox, setup: dict) -> None:
    """
    Run the adaptation process: samples, rounds, accepted checkpoints (see the module).

    ``setup``: ``live`` (the checkpoint to start from), ``base`` (the one the node was
    configured with: the reference set's yardstick; default ``live``), ``adaptation_dir`` and
    ``site`` (where accepted ones go), ``cap_bytes`` (the store's memory cap), ``disk_bytes``
    (the folder's disk bound, all sites), ``margin``, ``reference_share``, ``rounds``
    (:class:`Rounds`' fields), ``prior_sources`` (other sites to build this site's prior from
    first: ``learning.prior``), ``next_site_prior_samples`` (default
    :data:`NEXT_SITE_PRIOR_SAMPLES`), and for tests ``reference`` (a sample folder; default the
    shipped set), ``stride_s``, ``lr``, ``seed``. Messages in and out are
    ``live.protocol``'s: it sends a Status after each sampling and round, an
    Accepted for each model that goes live.
    """
    import torch

    lowest_priority()
    # the node stops it; a Ctrl-C to the terminal's process group must not print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    LiveWorker(inbox, outbox, setup).run()


class LiveWorker(PriorBuilding):
    """The worker process's state and its steps: receive, sample, train a round, accept."""

    def __init__(self, inbox, outbox, setup: dict):
        from ..model.checkpoint import load_checkpoint
        from .batches import augmentation_of
        from .train import mode_loss_of
        self.inbox, self.outbox, self.setup = inbox, outbox, setup
        # the checkpoint the node was configured with (every prior is fine-tuned from it); the
        # live one, ``setup["live"]``, moves on with each accepted model
        self.base_path = setup.get("base", setup["live"])
        self.live, self.payload = load_checkpoint(setup["live"])
        self.config = self.live.config
        self.augmentation = {**augmentation_of(self.payload),
                             "cruise_share": setup.get("cruise_share", CRUISE_SHARE)}
        self.mode_loss = mode_loss_of(self.payload)
        self.refused: Counter[str] = Counter()  # samples refused by the track checks, by reason
        self.refusals: Counter[str] = Counter()  # candidates refused by the gate, by reason
        self.rounds = Rounds.of(setup)
        self.gate = self._gate()
        self.recorder = self._new_recorder()
        self.site = SiteFolder(setup["adaptation_dir"], setup["site"]).make(setup.get("map", ""))
        self.site.remove_partials()  # what a kill cut short
        Priors(setup["adaptation_dir"]).remove_stale_partials()  # a prior's too
        self.disk_bytes = setup.get("disk_bytes")
        # the current site's samples take at most half the disk bound: the rest is for the
        # other sites' samples (the priors) and the models
        cap = setup["cap_bytes"]
        if self.disk_bytes:
            cap = min(cap, self.disk_bytes // 2)
        self.store = SampleStore(cap, self.site.store_dir)
        self.raster = None
        self.stopping = False
        self.lock = threading.Lock()
        self.rng = np.random.default_rng(setup.get("seed", 0))
        self.trained_at = 0  # store.added at the last round
        self.stored_at_last: int | None = None  # the store's size at the last round
        self.status = {"samples": 0, "rounds": 0, "accepted": 0, "evicted": 0,
                       "last_live_ade_m": None, "last_candidate_ade_m": None,
                       "state": "collecting"}

    def _gate(self) -> Gate:
        from ..model.checkpoint import load_checkpoint
        setup = self.setup
        base = load_checkpoint(self.base_path)[0]
        reference = (SampleSet.load(setup["reference"]) if setup.get("reference")
                     else load_reference(self.config.th, self.config.tf))
        if reference is not None and reference.th < self.config.th:
            reference = None
        return Gate(self.live, base, setup.get("margin", MARGIN),
                    setup.get("reference_share", REFERENCE_SHARE), reference)

    def _new_recorder(self) -> SampleRecorder:
        return SampleRecorder(self.config.th, self.config.tf,
                              self.setup.get("stride_s", STRIDE_S), refused=self.refused)

    def run(self) -> None:
        """Receive in a thread of its own (the node never waits); sample and train here."""
        threading.Thread(target=self.receive, daemon=True).start()
        if self.setup.get("prior_sources"):
            self.build_prior_while_sampling(list(self.setup["prior_sources"]))
        sampled_at = bounded_at = 0.0
        while not self.stopping:
            time.sleep(0.2)
            if self.disk_bytes and time.monotonic() - bounded_at >= DISK_EVERY_S:
                bounded_at = time.monotonic()
                removed = enforce_disk_bound(self.setup["adaptation_dir"], self.disk_bytes,
                                             self.site.site)
                self.status["disk_removed"] = self.status.get("disk_removed", 0) + len(removed)
            if time.monotonic() - sampled_at < SAMPLE_EVERY_S:
                continue
            sampled_at = time.monotonic()
            round_due = self.sample()
            sources = self.next_site_prior_sources()
            if sources:
                self.start_next_site_prior(sources)
            if round_due and self.train_round():
                self.outbox.put(protocol.Status(dict(self.status)))
        self.sample()  # what the recorder finished before the stop is stored, not dropped

    def receive(self) -> None:
        """Drain the inbox, also while a round trains."""
        from ..model.checkpoint import load_checkpoint
        while not self.stopping:
            try:
                message = self.inbox.get(timeout=0.5)
            except queue.Empty:
                continue
            with self.lock:
                if isinstance(message, protocol.Rows):
                    self.recorder.add(message.rows)
                elif isinstance(message, protocol.Raster):
                    self.raster = message.raster
                    self.site.save_raster(message.raster)  # to cut its samples again
                elif isinstance(message, protocol.Reset):  # the node's time base changed
                    self.recorder = self._new_recorder()
                elif isinstance(message, protocol.RolledBack):  # the node undid the last swap
                    self.live, self.payload = load_checkpoint(message.path)
                    self.setup["live"] = message.path
                    self.status["rolled_back"] = self.status.get("rolled_back", 0) + 1
                elif isinstance(message, protocol.Stop):
                    self.stopping = True

    def sample(self, state: str | None = None) -> bool:
        """
        Store the samples finished since the last call, report; whether a round is due.

        ``state``: what the status says the worker does, where it is not sampling for rounds.
        """
        with self.lock:
            part = self.recorder.take()
            raster = self.raster
        store = self.store
        if part is not None:
            store.add(part)
        self.status.update(samples=len(store), evicted=store.evicted, store_bytes=store.nbytes,
                           refused=dict(self.refused), refusals=dict(self.refusals))
        needs_map = self.config.variant == "GH" and raster is None
        ready = self.rounds.due(len(store), store.added - self.trained_at, self.stored_at_last)
        self.status["state"] = state or ("waiting for a map" if needs_map and ready else (
            "training" if ready else "collecting"))
        self.outbox.put(protocol.Status(dict(self.status)))
        return ready and not needs_map

    def train_round(self) -> bool:
        """Fine-tune a copy of the live model on the older samples; accept it if it is better."""
        parts = self.store.split(self.config.th, self.config.tf, self.raster)
        if parts is None:
            return False
        self.trained_at, self.stored_at_last = self.store.added, len(self.store)
        train, validation = parts
        self.live.eval()
        live_scores = validation_scores(self.live, validation)
        live_ade = live_scores["ade"]
        candidate = fine_tune(self.live, self.payload, train, self.rounds.steps(len(train)),
                              self.setup.get("lr", LEARNING_RATE), self.rng, self.augmentation)
        candidate_scores = validation_scores(candidate, validation)
        candidate_ade = candidate_scores["ade"]
        self.status.update(rounds=self.status["rounds"] + 1, last_live_ade_m=round(live_ade, 4),
                           last_candidate_ade_m=round(candidate_ade, 4),
                           last_round_train=len(train), last_round_validation=len(validation))
        reason, figures = self.gate.refusal(candidate, candidate_scores, live_scores)
        self.status["last_round"] = {"refused": reason, **figures}
        figures = {k: v for k, v in figures.items() if k != "broken"}
        self.status["refused_in_a_row"] = (self.status.get("refused_in_a_row", 0) + 1
                                           if reason is not None else 0)
        if reason is not None:
            self.refusals[reason] += 1
            self.status["refusals"] = dict(self.refusals)
        else:
            self.go_live(candidate, figures, len(train), len(validation))
        return True

    def go_live(self, candidate, figures: dict, trained: int, validated: int) -> None:
        """Write an accepted candidate whole, with its summary, and tell the node."""
        from ..model.checkpoint import save_checkpoint
        summary = {"site": self.site.site, "samples": trained + validated,
                   "train_samples": trained, "validation_samples": validated, **figures,
                   "round": self.status["rounds"], "adapted_from": self.setup["live"],
                   "written_unix_s": round(time.time(), 1)}
        kept = self.site.add_model(lambda path: save_checkpoint(path, candidate, {
            **self.payload.get("data_summary", {}), "adaptation": summary}), summary)
        self.live = candidate
        self.setup["live"] = str(kept.path)
        self.status["accepted"] += 1
        self.outbox.put(protocol.Accepted(str(kept.path), {**summary, "model": kept.number}))
