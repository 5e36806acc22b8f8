"""
A snapshot of the predictor for ``/diagnostics``: what it holds, counts and runs, at one moment.

The node's diagnostics (``ros.diagnostics``) read this and nothing else of the predictor, so the
predictor's parts can change without the node following them.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PredictorStatus:
    """See the module; ``scores`` are the realized ADE / FDE values, formatted for diagnostics."""

    tracks_held: int
    variant: str             # the main model's
    active_variant: str      # the model predicting now (the no-map model's while no map)
    has_map: bool
    no_map_model: bool       # a no-map model is loaded
    engine: str
    guard: str               # "engaged", "on" or "off"
    guard_description: str
    guard_switches: int
    updates_skipped: int
    late_observations: int
    history_resets: int
    rejected_inputs: int
    rejected_by_reason: dict
    rejected_detail: str
    unknown_agent_types: tuple[str, ...]
    scores: dict
    swap_watch: str          # "watching" while a swap is judged, "start" while a learnt model
    #                          is judged against the one the site started from, else ""
    rollbacks: int           # swaps undone because the new model proved worse
    start_rollbacks: int     # of which back to the model the site started from, between swaps
    last_rollback: str
    choice: str              # "" while the model choice does not run, else the published variant
    choice_switches: int
    shadow_failures: int     # shadow models that raised (each removed, not run there again)


def snapshot(core) -> PredictorStatus:
    """Take the status of a ``core.Predictor`` now."""
    rejections, guard = core.inputs.rejections, core.guard
    return PredictorStatus(
        tracks_held=len(core.buffers), variant=core.config.variant,
        active_variant=core.models.current(core.raster is not None).config.variant,
        has_map=core.raster is not None, no_map_model=core.models.no_map is not None,
        engine=core.models.main.engine,
        guard="engaged" if guard.engaged else "on" if guard.enabled else "off",
        guard_description=guard.state.describe(), guard_switches=guard.state.switches,
        updates_skipped=core.update_tracker.skipped, late_observations=core.update_tracker.late,
        history_resets=core.inputs.resets, rejected_inputs=rejections.total,
        rejected_by_reason=dict(rejections.by_reason), rejected_detail=rejections.summary(),
        unknown_agent_types=tuple(sorted(core.inputs.unknown_types)),
        scores=score_values(core.online_score),
        swap_watch="watching" if core.watch.watching is not None
        else "start" if core.watch.START in core.shadows.entries else "",
        rollbacks=core.watch.rollbacks, start_rollbacks=core.watch.start_rollbacks,
        last_rollback=core.watch.last or "",
        choice=(core.models.runner(core.choice.published()).config.variant
                if core.choice.active else ""), choice_switches=core.choice.switches,
        shadow_failures=core.shadows.failures)


def score_values(score) -> dict:
    """Report the realized ADE / FDE of the model and of constant velocity, rolling and total."""
    ade, fde, n = score.model.summary()
    cv_ade, cv_fde, _ = score.constant_velocity.summary()
    total_ade, total_fde, total_n = score.model.cumulative()
    total_cv_ade, total_cv_fde, _ = score.constant_velocity.cumulative()
    min_ade, min_fde, _ = score.best_mode.summary()
    return {"realized_ade_m": f"{ade:.3f}", "realized_fde_m": f"{fde:.3f}",
            # over all of the model's modes, as the benchmark scores (a single path: its own)
            "realized_min_ade_k_m": f"{min_ade:.3f}", "realized_min_fde_k_m": f"{min_fde:.3f}",
            "realized_miss_rate": f"{score.miss_rate():.3f}",
            "realized_samples": n,
            "realized_cv_ade_m": f"{cv_ade:.3f}", "realized_cv_fde_m": f"{cv_fde:.3f}",
            "cumulative_ade_m": f"{total_ade:.3f}", "cumulative_fde_m": f"{total_fde:.3f}",
            "cumulative_samples": total_n, "cumulative_cv_ade_m": f"{total_cv_ade:.3f}",
            "cumulative_cv_fde_m": f"{total_cv_fde:.3f}"}
