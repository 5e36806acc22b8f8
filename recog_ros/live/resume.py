"""
Where a site starts: its own model if it fits the configured checkpoint, and a folder to learn in.

The node's side (``node_side``) asks here before a site's worker starts: whether the adaptation
folder can be written at all (one that cannot leaves a frozen node, said once), and whether a
site's newest (or pinned) model may be resumed (``model.fit.SITE_MODEL``).
"""
from __future__ import annotations

from pathlib import Path

from .priors import prior_sources, Priors
from .protocol import writable_folder
from .sites import adaptation_root, map_digest, NO_MAP_SITE, SiteFolder
from ..common.errors import RecogError
from ..model.checkpoint import load_checkpoint
from ..model.fit import fit_problem, SITE_MODEL


def check_folder(folder: str) -> Path:
    """Return the adaptation folder, made if need be; RecogError (one line) if it is unwritable."""
    return writable_folder(adaptation_root(folder), f"adaptation_dir {folder}")


def resume_problem(site_model: Path, base: str, device: str = "cpu"):
    """
    (model, None) of a site's model to start from, or (None, why not) where it does not fit.

    It fits the configured checkpoint ``base`` by ``model.fit.SITE_MODEL`` (a site model of
    another checkpoint, or a file that does not load, is left where it is and named).
    """
    try:
        model, _ = load_checkpoint(site_model, device)
        configured, _ = load_checkpoint(base, device)
    except RecogError as error:
        return None, f"adaptation: not resuming from {site_model}: {error}"
    problem = fit_problem(SITE_MODEL, model.config, configured.config, "the checkpoint")
    if problem is not None:
        return None, f"adaptation: not resuming from {site_model}: {problem}"
    return model, None


class SiteEntering:
    """
    What :class:`node_side.LiveAdaptation` does to enter a site (its state is the node side's).

    A site's own model if it fits, else the prior of the other sites kept for exactly them,
    else the configured model; a learnt model stays live only while it beats the start
    (``predictor.shadow.SwapWatch``).
    """

    def _current_site(self) -> tuple[str, str, object]:
        """(site, role, raster) of the map the core predicts with now."""
        raster = self.core.raster
        if raster is not None:
            return map_digest(raster), "main", raster
        return NO_MAP_SITE, "no_map" if self.models.no_map is not None else "main", None

    def _enter(self, site: str, role: str, raster) -> None:
        """Make ``site`` the current one: its model (or the configured one) live, its setup."""
        base = self.base[role]
        source = (f"{raster.image.shape[1]} x {raster.image.shape[0]} cells from "
                  f"({raster.x_min:.1f}, {raster.y_max:.1f})" if raster is not None else "none")
        folder = SiteFolder(self.root, site).make(source)
        resumed = folder.resume()
        own, why_not = (resume_problem(resumed.path, base, self.device) if resumed is not None
                        else (None, None))
        if why_not:
            self.logger.warning(why_not)
        # the start: what a site with none of its own starts from, the prior of the other
        # sites kept for exactly them, else the configured model; a learnt model stays live
        # only while it beats it (``predictor.shadow.SwapWatch``)
        needs_map = role == "main" and self.models.config.variant == "GH"
        sources = prior_sources(self.root, site, needs_map)
        kept = Priors(self.root).find(sources, base) if sources else None
        start, self.start_path, self.prior = None, base, None
        if kept is not None:
            start, _ = resume_problem(kept.path, base, self.device)
            if start is not None:  # the prior is the site's own start only without a model
                self.start_path, self.prior = str(kept.path), None if own else kept.summary
        build = sources if own is None and start is None else []
        if start is None and (own is not None or (self.site is not None and role == self.role)):
            start = load_checkpoint(base, self.device)[0]  # another site's models stay there
        live_model = own if own is not None else start
        if live_model is None:  # the first site, the configured model live: it is the start
            self.models.set_start(self.models.runner(role), role)
        else:  # accepted before (here, or as the prior): not watched again
            self.models.swap(self.models.prepare(live_model, role), role, watch=False,
                             start=own is None)
            if own is not None:
                self.models.set_start(self.models.prepare(start, role), role)
        live = str(resumed.path) if own is not None else self.start_path
        self.site, self.role, self._raster = site, role, raster
        self.setup = {**self.common, "live": live, "base": base, "adaptation_dir": str(self.root),
                      "site": site, "map": source, "prior_sources": build}
        prior = (f", the prior of {len(self.prior['sources'])} other sites" if self.prior
                 else f", a prior of {len(build)} other sites to build first" if build else "")
        self.logger.info(f"adaptation: site {site} ({source}), {role} model from {live}{prior}")
