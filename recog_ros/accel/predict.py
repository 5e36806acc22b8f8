"""
Predictions on stored samples: a prepared model run over a sample set, batch by batch.

The one inference path outside the node: ``recog eval``, the bench's throughput, the plots and
every validation (each training epoch, ``recog adapt``, the live worker's gate) predict through
:func:`predict_modes`, on the runner the node uses (``runner.PreparedModel``), so what they
score is what the node publishes. A sample set is anything with ``target_hist`` (N, Th, F),
``future`` (N, Tf, 2), ``tf``, ``neighbours_of(index)`` and ``map_crops(index)``:
``learning.samples.SampleSet``.
"""
from __future__ import annotations

import numpy as np

from .runner import PreparedModel
from ..common.metrics import displacement_errors
from ..model.graph import build_graph_batch
from ..model.modes import ranked_modes
from ..model.network import ReCoG


def sample_graph(samples, index: np.ndarray, config, device="cpu"):
    """Build the graph batch of the chosen samples as they were recorded (no augmentation)."""
    hist, _, counts = samples.neighbours_of(index)
    patches = samples.map_crops(index) if config.variant == "GH" else None
    return build_graph_batch(config, samples.target_hist[index], hist, counts, patches, device)


def predict_modes(model: ReCoG | PreparedModel, samples, batch_size: int = 256,
                  device="cpu") -> tuple[np.ndarray, np.ndarray]:
    """
    (N, K, Tf, 2) paths in each sample's frame and (N, K) probabilities, most likely first.

    ``model`` is prepared here (``PreparedModel``) unless it is a runner already; prepare again
    after its weights change.
    """
    runner = model if isinstance(model, PreparedModel) else PreparedModel(model)
    config = runner.config
    paths, probabilities = [], []
    for start in range(0, len(samples), batch_size):
        index = np.arange(start, min(start + batch_size, len(samples)))
        ranked = ranked_modes(*runner(sample_graph(samples, index, config, device)),
                              config.mode_temperature)
        paths.append(ranked[0].cpu().numpy())
        probabilities.append(ranked[1].cpu().numpy())
    if not paths:
        return (np.zeros((0, config.modes, samples.tf, 2), np.float32),
                np.zeros((0, config.modes), np.float32))
    return np.concatenate(paths), np.concatenate(probabilities)


def predict(model: ReCoG | PreparedModel, samples, batch_size: int = 256,
            device="cpu") -> np.ndarray:
    """(N, Tf, 2) predictions in each sample's local frame: the most likely mode."""
    return predict_modes(model, samples, batch_size, device)[0][:, 0]


def most_likely_ade(model: ReCoG | PreparedModel, samples, device: str = "cpu") -> float:
    """
    Mean displacement over the horizon, in metres, of the model's most likely mode.

    What a checkpoint is chosen by: the path ``~/predictions`` carries.
    """
    prediction = predict(model, samples, device=device)
    return float(displacement_errors(prediction, samples.future).mean())
