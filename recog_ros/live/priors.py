"""
The priors under ``<adaptation_dir>/priors``: the configured model fine-tuned on other sites.

A site with no accepted model of its own starts from the prior of the other sites
(:func:`prior_sources`, :class:`Priors`; ``learning.prior`` builds them), never from one that
holds its own samples. Layout: ``priors/NNNN.pt`` and ``NNNN.json`` (which sites, which base,
the gate's figures), the newest :data:`KEEP_PRIORS` kept.
"""
from __future__ import annotations

from pathlib import Path
import time
from typing import Callable

from .sites import adaptation_root, add_numbered, NO_MAP_SITE, numbered_models, SiteModel, sites

PRIORS = "priors"  # the folder of the priors under adaptation_dir
KEEP_PRIORS = 3  # priors kept (the newest)
#: a site lends its samples to other sites' priors once it stored this many bytes of them
#: (about 200 samples of Th 30, Tf 50)
PRIOR_MIN_STORE_BYTES = 1 << 20
STALE_PARTIAL_S = 600.0  # a half-written prior older than this was left by a dead writer


def prior_sources(root: str | Path, site: str, needs_map: bool) -> list[str]:
    """
    Return the sites whose samples make ``site``'s prior: every other one with enough.

    ``site`` itself never (also when it has samples but no accepted model yet); with
    ``needs_map`` (a map model) only sites whose map raster is kept, and never the no-map site.
    """
    out = []
    for other in sites(root):
        if other.site == site or other.store_bytes() < PRIOR_MIN_STORE_BYTES:
            continue
        if needs_map and (other.site == NO_MAP_SITE or not other.raster_path.is_file()):
            continue
        out.append(other.site)
    return out


class Priors:
    """The priors under ``<adaptation_dir>/priors``: each one's sources in its summary."""

    def __init__(self, root: str | Path):
        self.path = adaptation_root(str(root)) / PRIORS

    def kept(self) -> list[SiteModel]:
        """Return every prior kept, oldest first; one without its summary names no sources."""
        return numbered_models(self.path, without_summary=False)

    def find(self, sources: list[str], base: str) -> SiteModel | None:
        """Return the newest prior made from the configured ``base`` on exactly ``sources``."""
        for prior in reversed(self.kept()):
            if sorted(prior.summary.get("sources", [])) == sorted(sources) \
                    and prior.summary.get("base") == str(base):
                return prior
        return None

    def add(self, write: Callable[[Path], None], summary: dict) -> SiteModel:
        """Keep a prior that passed its gates (``sites.add_numbered``); the oldest go."""
        return add_numbered(self.path, write, summary, "prior", KEEP_PRIORS)

    def remove_stale_partials(self, older_than_s: float = STALE_PARTIAL_S) -> list[str]:
        """
        Remove the half-written priors a stopped or killed worker left; return their names.

        Another node sharing the folder may be writing one now: a prior is written in one save
        of seconds, so only partials older than ``older_than_s`` are dead and removed.
        """
        removed = []
        for partial in self.path.glob(".*.partial") if self.path.is_dir() else []:
            try:
                if time.time() - partial.stat().st_mtime > older_than_s:
                    partial.unlink()
                    removed.append(partial.name)
            except OSError:  # gone meanwhile: what was asked for
                continue
        return removed
