"""
Checkpoints: one file with weights, the full model config and the training data summary.

Loading rebuilds the architecture from the stored config, so Th, Tf and the input variant
always come from the checkpoint. Every failure is a CheckpointError naming the file. Version 1
files (the map encoder's layers by position) load too: their keys are renamed to the layers'
names (:data:`LEGACY_LAYER_NAMES`). A multi-mode model (K > 1) is written as version 3, so
that a recog_ros from before modes refuses it in one line (its version check) instead of
loading a network it cannot run; a single-mode model is still written as version 2.
"""
from __future__ import annotations

import os
from pathlib import Path
import zipfile

import torch

from .network import ModelConfig, ReCoG
from ..common.errors import CheckpointError

FORMAT = "recog_ros-checkpoint"
VERSION = 2
MULTIMODE_VERSION = 3  # K > 1 modes (network.ModelConfig.modes)
READABLE_VERSIONS = (1, 2, 3)
#: the Sequential indices of checkpoints written before the layers had names (format version 1)
LEGACY_LAYER_NAMES = {f"map_encoder.{part}.{index}.": f"map_encoder.{part}.{name}."
                      for part, names in (("conv", {0: "conv1", 2: "bn1", 3: "conv2", 5: "bn2",
                                                    6: "conv3", 8: "bn3"}),
                                          ("fc", {1: "hidden", 3: "out"}))
                      for index, name in names.items()}
PACKAGED_DIR = Path(__file__).parent / "packaged"
# the single-path models: ReCoG GH as the paper has it, and the vehicle-graph GR the node
# predicts with while it has no map
PACKAGED_SINGLE = PACKAGED_DIR / "recog_gh_gru_gat_d4_th30_tf50.pt"
PACKAGED_SINGLE_NO_MAP = PACKAGED_DIR / "recog_gr_gru_gat_d4_th30_tf50.pt"
# the six-mode models (docs/model.md): the main one and its no-map model
PACKAGED_MODES = PACKAGED_DIR / "recog_gh_k6_gru_gat_d4_th30_tf50.pt"
PACKAGED_MODES_NO_MAP = PACKAGED_DIR / "recog_gr_k6_gru_gat_d4_th30_tf50.pt"
#: the default (``checkpoint`` empty, ``recog`` commands without one): the six-mode GH
PACKAGED = PACKAGED_MODES
PACKAGED_NO_MAP = PACKAGED_MODES_NO_MAP  # the default's no-map model


def packaged_no_map(modes: int) -> Path:
    """Name the packaged no-map model for a main model of ``modes`` modes (its K if packaged)."""
    return PACKAGED_MODES_NO_MAP if modes > 1 and PACKAGED_MODES_NO_MAP.is_file() \
        else PACKAGED_SINGLE_NO_MAP


def resolve(path: str | Path | None) -> Path:
    """
    Name the file a checkpoint argument means: ``None`` the packaged model, else the path.

    A bare file name that is not a file here but one of the packaged models (``ls
    recog_ros/model/packaged``) names that packaged model, so ``checkpoint:=recog_gh_k6_...pt``
    works from any folder.
    """
    if path is None:
        return PACKAGED
    path = Path(path)
    if not path.exists() and path.name == str(path) and (PACKAGED_DIR / path).is_file():
        return PACKAGED_DIR / path
    return path


def save_checkpoint(path: str | Path, model: ReCoG, data_summary: dict,
                    metrics: dict | None = None) -> None:
    """
    Write a checkpoint whole or not at all.

    It is written beside ``path`` and renamed over it: a reader (a node restarting, another
    process loading the site model) sees the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        version = VERSION if model.config.modes == 1 else MULTIMODE_VERSION
        torch.save({"format": FORMAT, "version": version, "config": model.config.to_dict(),
                    "state_dict": state, "data_summary": data_summary,
                    "metrics": metrics or {}}, partial)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def load_checkpoint(path: str | Path | None = None, device: str = "cpu") -> tuple[ReCoG, dict]:
    """(model in eval mode, the whole checkpoint dict) of the file ``resolve`` names."""
    path = resolve(path)
    if path.is_dir():
        raise CheckpointError(path, "is a folder, not a checkpoint file")
    if not path.is_file():
        raise CheckpointError(path, "checkpoint not found")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception:  # truncated zip, pickle garbage, wrong file type
        raise CheckpointError(path, _unreadable(path)) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(path, f"not a recog_ros checkpoint (missing format tag '{FORMAT}')")
    if payload.get("version") not in READABLE_VERSIONS:
        raise CheckpointError(path,
                              f"checkpoint version {payload.get('version')} is not supported "
                              f"(this recog_ros reads versions "
                              f"{', '.join(map(str, READABLE_VERSIONS))})")
    try:
        config = ModelConfig(**payload["config"])
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(path, f"invalid model config: {error}", column="config") from None
    model = ReCoG(config)
    try:
        state = payload["state_dict"]
        if payload["version"] == 1:
            state = {_named_layer(key): value for key, value in state.items()}
        model.load_state_dict(state, strict=True)
    except (RuntimeError, KeyError) as error:
        first = str(error).splitlines()[0] if str(error) else repr(error)
        raise CheckpointError(path,
                              f"weights do not match the config {config.variant}/{config.rnn}/"
                              f"{config.gnn}/{config.inputs}: {first}",
                              column="state_dict") from None
    model.to(device).eval()
    return model, payload


def _unreadable(path: Path) -> str:
    """Say in the project's words why torch could not read ``path`` (not torch's advice)."""
    try:
        with path.open("rb") as handle:
            head = handle.read(4)
        size = path.stat().st_size
    except OSError as error:
        return f"cannot be read ({error.strerror or error})"
    if size == 0:
        return "empty file, not a checkpoint"
    if head.startswith(b"PK"):
        try:
            with zipfile.ZipFile(path) as archive:
                damaged = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError, ValueError):
            damaged = "?"
        if damaged is not None:
            return "truncated or corrupt checkpoint (a damaged torch zip archive)"
        return ("a torch file that is not a recog_ros checkpoint (it holds Python objects other "
                "than tensors and plain values, which are not loaded)")
    return "not a checkpoint file (a recog_ros checkpoint is a torch zip archive; is it corrupt?)"


def _named_layer(key: str) -> str:
    """Rename a version-1 state-dict key: the map encoder's layer position becomes its name."""
    for legacy, named in LEGACY_LAYER_NAMES.items():
        if key.startswith(legacy):
            return named + key[len(legacy):]
    return key
