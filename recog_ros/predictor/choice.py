"""
The node publishes whichever of its models does best on the traffic it watches.

A map model (GH) reads the site's roads; where they read unlike the ones it was trained on (traffic
keeping left, other geometry) the vehicle-graph model it runs without a map (GR) can do better, on
real recordings at every site measured. With ``model_choice`` on, while there is a map the
model not published predicts in the shadow (``shadow``) on a share of each tick's targets, both
scored on the same predictions; when its realized ADE over a full window of
``model_choice_window`` pairs is below the published one's by ``guard_margin``, it is published
instead, and the other goes into the shadow with a fresh window (the margin and the fresh full
window are the hysteresis: over a window of a few seconds of traffic two close models trade
places on noise, each switch a little late). Constant velocity is the guard's, against
whichever model is published. Each switch is logged and counted. For a given stream it decides
the same every time. With live adaptation on (the default) the map model learns the site and
the choice goes on judging it: while the no-map model is published, each swap puts the new map
model in the shadow with a fresh window, so one that learnt to beat the no-map model goes out
again.
"""
from __future__ import annotations

from .shadow import Shadows
from ..common.evidence import beats


class ModelChoice:
    """Which of the main and no-map models goes out while there is a map (see the module)."""

    NAME = "choice"

    def __init__(self, models, shadows: Shadows, settings):
        self.models, self.shadows, self.settings = models, shadows, settings
        self.switches = 0
        self.last: str | None = None

    @property
    def active(self) -> bool:
        """Whether the choice runs: on, and a no-map model to choose."""
        return self.settings.model_choice and self.models.no_map is not None

    def published(self) -> str:
        """Name the slot published while there is a map: ``main`` or ``no_map``."""
        return "no_map" if self.models.prefer_no_map else "main"

    def prepare(self, has_map: bool) -> None:
        """Put the other model in the shadow before a tick, while there is a map and a choice."""
        if not (self.active and has_map):
            if self.models.prefer_no_map and not self.active:
                self.models.prefer_no_map = False  # turned off: back to the map model
            self.shadows.remove(self.NAME)
            return
        other = "main" if self.published() == "no_map" else "no_map"
        shadow = self.shadows.entries.get(self.NAME)
        if self.shadows.is_broken(self.models.runner(other)):
            return  # it raised in the shadow: the published model stays, without a choice
        if shadow is None or shadow.runner is not self.models.runner(other):
            self.shadows.add(self.NAME, self.models.runner(other), self.NAME,
                             self.settings.model_choice_window)

    def decide(self) -> str | None:
        """After scoring: publish the shadow's model once it did better by the margin."""
        shadow = self.shadows.entries.get(self.NAME)
        if shadow is None:
            return None
        shadow_ade, _, n = shadow.score.a.summary()
        published_ade, _, _ = shadow.score.b.summary()
        if n < self.settings.model_choice_window or not beats(shadow_ade, published_ade,
                                                              self.settings.guard_margin):
            return None
        before = self.published()
        self.models.prefer_no_map = before == "main"
        self.shadows.remove(self.NAME)
        self.switches += 1
        names = {"main": self.models.main.config.variant,
                 "no_map": self.models.no_map.config.variant}
        self.last = (f"model choice: publishing {names[self.published()]} instead of "
                     f"{names[before]}: realized ADE {shadow_ade:.3f} m against "
                     f"{published_ade:.3f} m on the same {n} predictions")
        return self.last
