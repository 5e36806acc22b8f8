"""
The models a tick runs: the main model and its no-map model, prepared once on one engine.

A map model (GH) never saw an empty map in training, so while the node has no map its no-map
model (a GR or R model of the same Th and Tf) predicts instead. Both are prepared once on the
``engine`` the node was asked for; an engine that cannot run here falls back to torch, and the
reason is kept for the log (``engine_note``).

Live adaptation replaces the main model: :meth:`TickModels.prepare` builds the replacement's
runner on the caller's thread, off the tick, and :meth:`TickModels.swap` puts it in place with
one assignment. A tick takes its runner once (:meth:`TickModels.current`), so it runs on the
old model or the new one, never on a mixture. Which models may stand in for which is
``model.fit``'s rule.
"""
from __future__ import annotations

from ..accel.engines import runner_with_fallback
from ..model.fit import check_fit, NO_MAP_MODEL, REPLACEMENT
from ..model.network import ReCoG


class TickModels:
    """The main model's runner, the no-map model's, and the swap (see the module)."""

    def __init__(self, model: ReCoG, no_map_model: ReCoG | None = None, engine: str = "auto",
                 device: str = "cpu", engine_threads: int = 1):
        """
        Prepare ``model`` and, for a GH model, ``no_map_model`` on ``engine``.

        ``engine_threads`` is each engine call's own thread count (torch's intra-op count).
        """
        self.device = device
        self.engine = engine
        self.engine_threads = engine_threads
        self.config = model.config  # fixed for the node's life: Th, Tf, K, the variant
        self.main, self.engine_note = runner_with_fallback(model.to(device).eval(), engine,
                                                           engine_threads)
        self.no_map = None
        self._replaced = None  # (role, replaced runner, new runner) of the last watched swap
        # the runner each slot started from at the current site (the configured model or the
        # prior): a learnt model stays live only while it beats it (``shadow.SwapWatch``)
        self.started: dict[str, object] = {}
        self.prefer_no_map = False  # the model choice publishes the no-map model with a map
        if no_map_model is not None and model.config.variant == "GH":
            check_fit(NO_MAP_MODEL, no_map_model.config, model.config)
            self.no_map, _ = runner_with_fallback(no_map_model.to(device).eval(), engine,
                                                  engine_threads)
        self.started = {"main": self.main, "no_map": self.no_map}

    def current(self, has_map: bool):
        """Return the runner a tick takes: the no-map model's while a map model has no map."""
        return self.runner(self.role(has_map))

    def role(self, has_map: bool) -> str:
        """
        Name the slot predicting now: ``no_map`` while a map model has no map, else ``main``.

        With a map, ``no_map`` too while the model choice prefers it (``choice``).
        """
        if self.no_map is not None and (not has_map or self.prefer_no_map):
            return "no_map"
        return "main"

    def prepare(self, model: ReCoG, role: str = "main"):
        """
        Build a replacement's runner on the caller's thread.

        ``role`` ``main`` replaces the main model (``model.fit.REPLACEMENT``), ``no_map`` the
        no-map model (``model.fit.NO_MAP_MODEL``).
        """
        if role == "main":
            check_fit(REPLACEMENT, model.config, self.config)
        else:
            check_fit(NO_MAP_MODEL, model.config, self.config)
        runner, _ = runner_with_fallback(model.to(self.device).eval(), self.engine,
                                         self.engine_threads)
        return runner

    def swap(self, runner, role: str = "main", watch: bool = True, start: bool = False) -> None:
        """
        Put a prepared runner in a model's place: one assignment, between two ticks.

        ``watch``: the tick keeps the replaced model in the shadow until the swap is judged
        (``shadow.SwapWatch``); a resumed or rolled-back model is not watched. ``start``: the
        runner is also what the slot starts from at this site (the configured model, a prior).
        """
        previous = self.runner(role)
        if role == "main":
            self.main = runner
        else:
            self.no_map = runner
        self._replaced = (role, previous, runner) if watch and previous is not None else None
        if start:
            self.started[role] = runner

    def set_start(self, runner, role: str = "main") -> None:
        """Name what the slot started from at this site, where a resumed model is live."""
        self.started[role] = runner

    def runner(self, role: str):
        """Return the runner in a model slot: ``main`` or ``no_map``."""
        return self.main if role == "main" else self.no_map

    def take_replaced(self):
        """(role, replaced runner, new runner) of a watched swap since the last call, or None."""
        replaced, self._replaced = self._replaced, None
        return replaced

    def describe(self) -> str:
        """One line for the log: the model and the inference paths it takes."""
        c = self.config
        no_map = ""
        if self.no_map is not None:
            other = self.no_map.config
            no_map = f"; without a map: {other.variant}" + (
                f" K={other.modes}" if other.modes > 1 else "")
        modes = f" K={c.modes} modes ({c.mode_decoder} decoder)" if c.modes > 1 else ""
        return (f"model {c.variant}/{c.rnn}/{c.gnn}/{c.inputs} Th={c.th} Tf={c.tf}{modes}"
                f"{no_map}; {self.main.describe()}")
