"""
The training losses: the paper's ADE, and winner-takes-all over K modes with their scores.

``recog train`` and the live adaptation worker minimise :func:`multimodal_loss`; with K = 1 it is
the paper's :func:`ade_loss`, bit for bit.
"""
from __future__ import annotations

import torch
from torch import nn

#: the weight of the cross-entropy on which mode was best against the best mode's ADE (metres)
MODE_SCORE_WEIGHT = 1.0


def ade_loss(prediction: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """Mean over samples and steps of the Euclidean displacement (the paper's ADE)."""
    return torch.linalg.vector_norm(prediction - future, dim=-1).mean()


def multimodal_loss(paths: torch.Tensor, logits: torch.Tensor, future: torch.Tensor,
                    top_weight: float = 0.0, endpoint_weight: float = 0.0) -> torch.Tensor:
    """
    Winner-takes-all: the error of each sample's best mode, + cross-entropy on which mode that was.

    Only the best mode is pulled toward the future, so the modes spread over the futures instead
    of each averaging them (HiVT, QCNet train the same way, on a Laplace NLL); the scores learn
    how often each mode wins. A mode's error is its ADE plus ``endpoint_weight`` times its final
    displacement: with the end point weighed in, the winner is the mode that ends where the
    target ends, so the modes learn to end apart (on other exits, as MTR picks its winner by the
    end point) rather than to be speed profiles of one path, whose ADEs differ little.
    ``top_weight`` adds the ADE of the mode scored most likely, the path ``~/predictions``
    carries. With K = 1 this is ``ade_loss``, bit for bit (the cross-entropy of one mode is 0).
    """
    if paths.shape[1] == 1:
        return ade_loss(paths[:, 0], future)
    displacement = torch.linalg.vector_norm(paths - future.unsqueeze(1), dim=-1)  # (B, K, Tf)
    ade = displacement.mean(dim=-1)
    errors = ade + endpoint_weight * displacement[..., -1] if endpoint_weight else ade
    best = errors.argmin(dim=1)
    loss = (errors.gather(1, best.unsqueeze(1)).mean()
            + MODE_SCORE_WEIGHT * nn.functional.cross_entropy(logits, best))
    if top_weight:
        top = logits.detach().argmax(dim=1, keepdim=True)
        loss = loss + top_weight * ade.gather(1, top).mean()
    return loss
