"""
Checkpoints: one file with weights, the full model config and the training data summary.

Loading rebuilds the architecture from the stored config, so Th, Tf and the input variant
always come from the checkpoint. Every failure is a CheckpointError naming the file.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .network import ModelConfig, ReCoG
from ..common.errors import CheckpointError

FORMAT = "recog_ros-checkpoint"
VERSION = 1
PACKAGED_DIR = Path(__file__).parent / "packaged"
PACKAGED = PACKAGED_DIR / "recog_gh_gru_gat_d4_th30_tf50.pt"
# the vehicle-graph model the node predicts with while it has no map
PACKAGED_NO_MAP = PACKAGED_DIR / "recog_gr_gru_gat_d4_th30_tf50.pt"


def save_checkpoint(path: str | Path, model: ReCoG, data_summary: dict,
                    metrics: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save({"format": FORMAT, "version": VERSION, "config": model.config.to_dict(),
                "state_dict": state, "data_summary": data_summary, "metrics": metrics or {}}, path)


def load_checkpoint(path: str | Path | None = None, device: str = "cpu") -> tuple[ReCoG, dict]:
    """(model in eval mode, the whole checkpoint dict). ``None`` loads the packaged model."""
    path = Path(path) if path is not None else PACKAGED
    if not path.is_file():
        raise CheckpointError(path, "checkpoint not found")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as error:  # truncated zip, pickle garbage, wrong file type
        reason = f"not a readable checkpoint (truncated or corrupt?): {error}"
        raise CheckpointError(path, reason) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(path, f"not a recog_ros checkpoint (missing format tag '{FORMAT}')")
    if payload.get("version") != VERSION:
        raise CheckpointError(path,
                              f"checkpoint version {payload.get('version')} is not supported "
                              f"(this recog_ros reads version {VERSION})")
    try:
        config = ModelConfig(**payload["config"])
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(path, f"invalid model config: {error}", column="config") from None
    model = ReCoG(config)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, KeyError) as error:
        first = str(error).splitlines()[0] if str(error) else repr(error)
        raise CheckpointError(path,
                              f"weights do not match the config {config.variant}/{config.rnn}/"
                              f"{config.gnn}/{config.inputs}: {first}",
                              column="state_dict") from None
    model.to(device).eval()
    return model, payload
