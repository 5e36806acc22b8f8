"""
K futures per target and a probability each: the part of ReCoG beyond the paper's single path.

With ``ModelConfig.modes`` K > 1 the encoders and the graph are shared by the modes and the
decoder emits K futures, in one of two ways (``MODE_DECODERS``): ``heads`` runs RNN_dec once and
FC4 emits K positions per step (a shared GRU with mode-specific heads, as MTP does);
``embedding`` adds a learned embedding of each mode to the decoder's input and runs RNN_dec over
K x B rows. A scoring head gives each mode a logit from the decoder's input and that mode's own
path, so it can judge where the mode goes against what the target sees. At K = 1 every function
here is the identity of the paper's network (one row per target, one path, logit 0).

The layers keep the names checkpoints store them under (``mode_embedding``, ``mode_scores``):
they are attributes of :class:`network.ReCoG` itself, made by :func:`add_layers`.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Callable

import torch
from torch import nn

#: how K > 1 modes leave the decoder (see the module)
MODE_DECODERS = ("heads", "embedding")


def paths_per_row(config) -> int:
    """Count the paths FC4 emits per decoder row: K with the ``heads`` decoder, else one."""
    return config.modes if config.modes > 1 and config.mode_decoder == "heads" else 1


def add_layers(model: nn.Module, decoder_in: int, activation: Callable[[], nn.Module]) -> None:
    """Give a K > 1 model its mode embedding (``embedding`` decoder) and its scoring head."""
    c = model.config
    if c.mode_decoder == "embedding":
        model.mode_embedding = nn.Embedding(c.modes, decoder_in)
    model.mode_scores = nn.Sequential(OrderedDict([
        ("hidden", nn.Linear(decoder_in + 2 * c.tf, c.feature)), ("act1", activation()),
        ("hidden2", nn.Linear(c.feature, c.feature)), ("act2", activation()),
        ("out", nn.Linear(c.feature, 1))]))


def decoder_rows(model: nn.Module, decoder_input: torch.Tensor) -> torch.Tensor:
    """Make RNN_dec's input rows: (B, D), or (K x B, D) mode-major with the mode embeddings."""
    c = model.config
    if c.modes == 1 or c.mode_decoder == "heads":
        return decoder_input
    return (decoder_input.unsqueeze(0) + model.mode_embedding.weight.unsqueeze(1)).flatten(0, 1)


def arrange(config, out: torch.Tensor) -> torch.Tensor:
    """
    Lay FC4's output out as modes: (R, Tf, 2 x paths per row) -> (B, K, Tf, 2).

    R = B rows, or K x B mode rows (mode-major) with the ``embedding`` decoder.
    """
    if config.modes == 1:
        return out.unsqueeze(1)
    if config.mode_decoder == "heads":  # (B, Tf, K * 2): K positions per step
        return out.view(out.shape[0], config.tf, config.modes, 2).transpose(1, 2)
    return out.view(config.modes, -1, config.tf, 2).transpose(0, 1)


def logits(model: nn.Module, decoder_input: torch.Tensor, paths: torch.Tensor,
           input_scale: float) -> torch.Tensor:
    """
    Score the modes: (B, D) decoder input, (B, K, Tf, 2) paths -> (B, K), zeros for K = 1.

    The paths enter as given (the scores do not move them: the regression alone does), at the
    network's input scale.
    """
    if model.config.modes == 1:
        return decoder_input.new_zeros(decoder_input.shape[0], 1)
    k = paths.shape[1]
    per_mode = torch.cat([decoder_input.unsqueeze(1).expand(-1, k, -1),
                          paths.detach().flatten(2) * input_scale], dim=2)
    return model.mode_scores(per_mode).squeeze(2)


def ranked_modes(paths: torch.Tensor, logits: torch.Tensor, temperature: float = 1.0
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """
    (B, K, Tf, 2) paths, (B, K) logits -> paths and probabilities, most likely first.

    ``temperature`` is the model's fitted one (``ModelConfig.mode_temperature``): it changes how
    sure the probabilities are, never which mode comes first.
    """
    probabilities = torch.softmax(logits.float() / temperature, dim=1)
    order = torch.argsort(probabilities, dim=1, descending=True, stable=True)
    return (paths.gather(1, order[:, :, None, None].expand_as(paths)),
            probabilities.gather(1, order))
