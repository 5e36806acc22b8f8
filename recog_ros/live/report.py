"""
What the node says about its learning in ``/diagnostics``: whether it learns the site, and why not.

One place for the ``adaptation_*`` keys (docs/interface.md), read from the node's side
(``node_side.LiveAdaptation``) and the worker's last status.
"""
from __future__ import annotations

from .protocol import GATE_REFUSALS, SAMPLE_REFUSALS


# candidates refused in a row before diagnostics say the site does not learn
NOT_LEARNING_AFTER = 3


def _next_site_prior(built: dict | None) -> str:
    """Say what became of the next site's prior: not yet, building, kept (where) or refused."""
    if not built:
        return ""
    sources = f"{len(built['sources'])} sites"
    if built.get("refused") == "building":
        return f"building from {sources}"
    if built.get("refused"):
        return f"refused ({built['refused']}), from {sources}"
    return f"kept from {sources}" + (f": {built['path']}" if built.get("path") else "")


def _figure(values: dict, key: str) -> str:
    value = values.get(key)
    return f"{value:.3f}" if isinstance(value, float) else ""


class Reporting:
    """The diagnostics part of :class:`node_side.LiveAdaptation` (its state is the node side's)."""

    def learning(self) -> str:
        """Whether the node learns the site now, and why not (one line for diagnostics)."""
        status = self.worker_status
        if self.frozen_because:
            return f"no: {self.frozen_because}"
        if not self.running:
            return "no: adaptation is off"
        if self.process is None:
            return "no: the worker is down, restarting"
        state = status.get("state", "")
        if state == "waiting for a map":
            return "no: waiting for a map (a map model learns only with one)"
        refused = status.get("refused_in_a_row", 0)
        if refused >= NOT_LEARNING_AFTER:
            reason = status.get("last_round", {}).get("refused") or "validation"
            return (f"no: the last {refused} candidates were refused ({reason}); the live model "
                    "stays")
        samples, first = status.get("samples", 0), self.common["rounds"]["min_samples"]
        if not status.get("rounds") and samples < first:
            return f"yes: collecting, {samples} of {first} samples for the first round"
        return f"yes: {state}" if state else "yes"

    def values(self) -> dict:
        status = self.worker_status
        last_round = status.get("last_round", {})
        swap = self.last_swap or {}
        prior = self.prior or {}
        return {"adaptation": ("frozen" if self.frozen_because else "off") if not self.running
                else "on",
                "adaptation_learning": self.learning(),
                "adaptation_prior_sources": " ".join(prior.get("sources", [])),
                # the prior the next new site will start from, built here ahead of it
                "adaptation_next_site_prior": _next_site_prior(status.get("next_site_prior")),
                "adaptation_worker": ("running" if self.process is not None else "down")
                if self.running else "stopped",
                "adaptation_site": self.site or "", "adaptation_role": self.role,
                "adaptation_worker_deaths": self.deaths,
                "adaptation_state": status.get("state", ""),
                "adaptation_samples": status.get("samples", 0),
                "adaptation_evicted": status.get("evicted", 0),
                "adaptation_rounds": status.get("rounds", 0),
                "adaptation_last_live_ade_m": status.get("last_live_ade_m") or "",
                "adaptation_last_candidate_ade_m": status.get("last_candidate_ade_m") or "",
                # the last candidate on the reference set, and the configured checkpoint there
                "adaptation_last_reference_ade_m": _figure(last_round, "reference_ade_m"),
                "adaptation_reference_base_ade_m": _figure(last_round, "reference_base_ade_m"),
                "adaptation_last_refused": last_round.get("refused") or "",
                # K > 1: the top mode's calibration error on the last round's newest slice
                "adaptation_last_live_ece": _figure(last_round, "validation_ece_before"),
                "adaptation_last_candidate_ece": _figure(last_round, "validation_ece_after"),
                "adaptation_swaps": self.swaps,
                "adaptation_live_model": self.setup.get("live", ""),
                "adaptation_swap_validation_ade_m": (
                    f"{swap['validation_ade_before_m']:.3f} -> "
                    f"{swap['validation_ade_after_m']:.3f}" if swap else ""),
                # samples refused by the track checks, candidates refused by the gate
                **{f"adaptation_refused_samples_{reason}": status.get("refused", {}).get(reason, 0)
                   for reason in SAMPLE_REFUSALS},
                **{f"adaptation_refusals_{reason}": status.get("refusals", {}).get(reason, 0)
                   for reason in GATE_REFUSALS}}
