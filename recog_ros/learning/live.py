"""
Live site adaptation: the samples a node's own traffic gives, and the process that learns them.

The node hands every accepted observation to the worker (:func:`worker_main`, a process of its
own at the lowest priority, one thread of arithmetic) as rows of
``common.adaptation_protocol.ROW_FIELDS``; the messages both ways are that module's types.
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
from dataclasses import dataclass
import math
import os
import queue
import signal
import threading
import time

import numpy as np

from .acceptance import accept_scores, MARGIN, validation_scores
from .adaptation import LEARNING_RATE
from .live_samples import SampleRecorder, SampleStore
from .prior import fine_tune, pooled_samples, site_sources, train_prior
from .reference import load_reference
from .samples import SampleSet
from .sanity import failed_cases, passed_cases
from ..accel.predict import most_likely_ade
from ..common import adaptation_protocol as protocol
from ..common.sites import enforce_disk_bound, NO_MAP_SITE, prior_sources, Priors, SiteFolder

STRIDE_S = 1.0             # between anchor frames of the live samples
REFERENCE_SHARE = 1.0      # ... and at most this much worse than the base on the reference set
SAMPLE_EVERY_S = 2.0       # how often the recorder is asked for finished samples
DISK_EVERY_S = 30.0        # how often the adaptation folder is held to its disk bound
# lone cars cruising on a straight road in every round's batches (``train.make_batch``): a site
# whose cars slow before every entry must not teach that a lone car on an open road slows
CRUISE_SHARE = 0.05
BATCH = 64
# the site's own stored samples before its worker builds the prior a new site starts from (the
# sites learnt so far, this one included): once a session, so that the next site finds it ready
NEXT_SITE_PRIOR_SAMPLES = 2000


@dataclass(frozen=True)
class Rounds:
    """
    When a round trains and for how long: the node's ``adaptation_*`` round parameters.

    The first round runs once ``min_samples`` are stored; each next one once the store grew by
    ``growth`` of its size at the last round (at least ``MIN_NEW`` samples), so rounds come
    often while there is little to learn from and less often as the store fills. A round makes
    ``passes`` over the training part, at most ``max_steps`` batches of 64.
    """

    min_samples: int = 300
    growth: float = 0.25
    passes: float = 2.0
    max_steps: int = 1000
    MIN_NEW = 50

    @classmethod
    def of(cls, setup: dict) -> "Rounds":
        return cls(**setup.get("rounds", {}))

    def due(self, stored: int, added_since: int, stored_at_last: int | None) -> bool:
        """Whether a round should run now."""
        if stored < self.min_samples:
            return False
        if stored_at_last is None:
            return True
        return added_since >= max(self.MIN_NEW, self.growth * stored_at_last)

    def steps(self, train: int) -> int:
        """Batches of one round over ``train`` samples."""
        return int(min(self.max_steps, max(1, math.ceil(self.passes * train / BATCH))))


class Gate:
    """
    Whether a candidate goes live: all three of docs/interface.md's rules, each refusal named.

    ``validation``: it beats the live model on the newest slice by the margin (and is finite);
    ``reference``: on the reference set (``reference``) its ADE is at most ``share`` above the
    base model's (the checkpoint the node was configured with); ``sanity``: it passes every
    kinematic sanity case (``sanity``) its starting model passed. A refusal is counted by the
    first rule broken, in that order; the figures name every rule broken.
    """

    def __init__(self, start, base, margin: float = MARGIN, share: float = REFERENCE_SHARE,
                 reference: SampleSet | None = None):
        self.margin, self.share, self.reference = margin, share, reference
        self.required = passed_cases(start)
        self.baseline = (most_likely_ade(base, reference) if reference is not None else None)

    def refusal(self, candidate, candidate_scores: dict, live_scores: dict
                ) -> tuple[str | None, dict]:
        """
        Judge a candidate: (the first rule it breaks or None, the figures it was judged by).

        The scores are :func:`validation_scores`' on the newest slice, the candidate's and the
        live model's.
        """
        figures = {"validation_ade_before_m": live_scores["ade"],
                   "validation_ade_after_m": candidate_scores["ade"]}
        if "brier_min_fde" in live_scores:
            figures.update(validation_brier_min_fde_before_m=live_scores["brier_min_fde"],
                           validation_brier_min_fde_after_m=candidate_scores["brier_min_fde"],
                           validation_ece_before=live_scores["ece"],
                           validation_ece_after=candidate_scores["ece"])
        broken = ([] if accept_scores(candidate_scores, live_scores, self.margin)
                  else ["validation"])
        if self.reference is not None:
            ade = most_likely_ade(candidate, self.reference)
            figures.update(reference_ade_m=ade, reference_base_ade_m=self.baseline)
            if not ade <= self.baseline * (1.0 + self.share):
                broken.append("reference")
        figures["sanity_failed"] = failed_cases(candidate, self.required)
        if figures["sanity_failed"]:
            broken.append("sanity")
        figures["broken"] = broken
        return (broken[0] if broken else None), figures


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
    ``common.adaptation_protocol``'s: it sends a Status after each sampling and round, an
    Accepted for each model that goes live.
    """
    import torch

    lowest_priority()
    # the node stops it; a Ctrl-C to the terminal's process group must not print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    LiveWorker(inbox, outbox, setup).run()


class LiveWorker:
    """The worker process's state and its steps: receive, sample, train a round, accept."""

    def __init__(self, inbox, outbox, setup: dict):
        from ..model.checkpoint import load_checkpoint
        from .train import augmentation_of, mode_loss_of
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

    def build_prior_while_sampling(self, sources: list[str]) -> None:
        """
        Build the site's prior (:meth:`build_prior`) while its own samples keep going to its store.

        A prior takes minutes of an idle core, longer on a busy host; the site's samples
        finished meanwhile are stored as they come, so a node stopped before the prior is done
        keeps them (on a 5-minute replay of a busy merge the build outlasted the replay).
        """
        building = threading.Event()
        building.set()

        def keep_sampling() -> None:
            while building.is_set() and not self.stopping:
                time.sleep(SAMPLE_EVERY_S)
                if building.is_set():
                    self.sample(state=self.status["state"])

        sampler = threading.Thread(target=keep_sampling, daemon=True)
        sampler.start()
        try:
            self.build_prior(sources)
        finally:
            building.clear()
            sampler.join()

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

    def next_site_prior_sources(self) -> list[str] | None:
        """
        Return the sources of the prior a new site would start from, when it is time to build it.

        A prior built when a new site starts takes the worker's first minutes there, while the
        site is served by the configured model; built here, ahead, the next new site starts
        from it at its first tick. Once a session, once this site has stored
        :data:`NEXT_SITE_PRIOR_SAMPLES` (and its raster, for a map model), and only when no
        prior of exactly these sites from the configured model is kept yet.
        """
        if self.status.get("next_site_prior") is not None or self.site.site == NO_MAP_SITE \
                or len(self.store) < self.setup.get("next_site_prior_samples",
                                                    NEXT_SITE_PRIOR_SAMPLES):
            return None
        needs_map = self.config.variant == "GH"
        sources = prior_sources(self.setup["adaptation_dir"], "", needs_map)
        if self.site.site not in sources:  # its raster or enough of its samples not stored yet
            return None
        kept = Priors(self.setup["adaptation_dir"]).find(sources, self.base_path)
        if kept is not None:
            self.status["next_site_prior"] = {"sources": sources, "refused": None, "kept": True,
                                              "path": str(kept.path)}
            return None
        return sources

    def start_next_site_prior(self, sources: list[str]) -> None:
        """
        Build the next site's prior in a thread of its own, beside this site's rounds.

        The rounds run one torch thread and leave the host's second core to the node, which
        mostly idles between ticks; built before a round instead, the prior held a busy site's
        own rounds back for minutes just when they paid most. Both threads stay at the lowest
        priority, so a tick still takes either core at once.
        """
        self.status["next_site_prior"] = {"sources": sources, "refused": "building"}

        def build() -> None:
            try:
                self.build_prior(sources, next_site=True)
            except Exception as error:  # this site's rounds go on; the next site builds its own
                self.status["next_site_prior"] = {"sources": sources,
                                                  "refused": f"failed: {error!r}"[:200]}

        threading.Thread(target=build, daemon=True).start()

    def build_prior(self, names: list[str], next_site: bool = False) -> bool:
        """
        Fine-tune the configured model on ``names``' samples; keep it if it passes the gate.

        The gate is the rounds' (``Gate``): better than the configured model on the sources'
        newest samples by the margin, the reference set, the sanity cases. The site's own prior
        (``next_site`` False: built from the other sites, the live model still the configured
        one) goes live; the next site's (this one among its sources) is only kept. Whether it
        was kept.
        """
        from ..model.checkpoint import load_checkpoint, save_checkpoint
        key = "next_site_prior" if next_site else "prior"
        if not next_site:  # the next site's is built beside this site's rounds, their state
            self.status.update(state=f"building a prior from {len(names)} sites")
        self.status[key] = {"sources": names, "refused": "building"}
        self.outbox.put(protocol.Status(dict(self.status)))
        start, payload, gate, rng = self.live, self.payload, self.gate, self.rng
        if next_site:
            start, payload = load_checkpoint(self.base_path)
            gate = Gate(start, start, self.gate.margin, self.gate.share, self.gate.reference)
            rng = np.random.default_rng(self.setup.get("seed", 0) + 1)  # not the rounds' one
        pooled = pooled_samples(site_sources(self.setup["adaptation_dir"], names,
                                             self.config.variant == "GH"),
                                self.config.th, self.config.tf)
        if pooled is None:
            self.status[key] = {"sources": names, "refused": "no samples"}
            return False
        train, validation = pooled
        candidate, reason, figures = train_prior(start, payload, pooled, gate,
                                                 self.setup.get("lr", LEARNING_RATE), rng,
                                                 self.augmentation)
        summary = {"kind": "prior", "sources": names, "used": list(train.scenarios),
                   "base": self.base_path, "built_at": self.site.site,
                   "train_samples": len(train), "validation_samples": len(validation),
                   **{k: v for k, v in figures.items() if k != "broken"},
                   "written_unix_s": round(time.time(), 1)}
        # each status is set whole: the rounds' thread sends statuses meanwhile
        result = {"sources": names, "refused": reason,
                  "validation_ade_before_m": figures["validation_ade_before_m"],
                  "validation_ade_after_m": figures["validation_ade_after_m"]}
        if reason is not None:
            self.status[key] = result
            return False
        kept = Priors(self.setup["adaptation_dir"]).add(
            lambda path: save_checkpoint(path, candidate, {
                **payload.get("data_summary", {}), "adaptation": summary}), summary)
        self.status[key] = {**result, "path": str(kept.path), "kept": True}
        if next_site:
            self.outbox.put(protocol.Status(dict(self.status)))
            return True
        self.live = candidate
        self.setup["live"] = str(kept.path)
        self.outbox.put(protocol.Accepted(str(kept.path), {**summary, "prior": kept.number}))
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
