"""
The priors a live worker builds: its own site's from the others, and the next new site's.

A new site starts from a prior, the configured model fine-tuned on the samples of the sites
learnt before (``learning.prior``): built by the worker of the new site when it starts, or, once
a session, ahead by the worker of a site that has stored enough, so that the next new site
finds it ready at its first tick. :class:`PriorBuilding` is that part of
:class:`learning.live.LiveWorker` (its state is the worker's).
"""
from __future__ import annotations

import threading
import time

import numpy as np

from .adaptation import LEARNING_RATE
from .prior import pooled_samples, site_sources, train_prior
from .rounds import Gate, SAMPLE_EVERY_S
from ..live import protocol
from ..live.priors import prior_sources, Priors
from ..live.sites import NO_MAP_SITE


# the site's own stored samples before its worker builds the prior a new site starts from (the
# sites learnt so far, this one included): once a session, so that the next site finds it ready
NEXT_SITE_PRIOR_SAMPLES = 2000


class PriorBuilding:
    """The live worker's priors (see the module): the methods that build and keep them."""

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
        own rounds back for minutes just when they paid most; made to train only between the
        rounds, it did not finish within a 6-minute session at a busy site, whose rounds run
        back to back (docs/adaptation.md, runs that missed). Both threads stay at the lowest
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
