"""
How ``recog train`` makes a model: the architecture's defaults and the staged K-mode schedule.

The training policy, apart from the command line that reads its flags: which architecture a
training without ``--init`` builds (``ARCHITECTURE``), when a K-mode model is trained in stages
(``mode_schedule``) and what the stages are (``MODE_STAGES``, ``train_in_stages``).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from .distributed import join_process_group, leave_process_group
from .train import LEARNING_RATE, train
from ..common.errors import RecogError
from ..model.network import ModelConfig


#: ``recog train --modes K`` (K > 1) by default: one path first, then these stages, each from the
#: last one's best epoch, each with its own Adam and schedule. The packaged six-mode GH is this
#: default run from the packaged GH (``make model-modes``). Modes trained from scratch as each
#: other's alternatives give a most likely mode worse than one path's, because the mode scored
#: likeliest is one branch, not the average one path learns; started from one path it keeps that
#: path's quality (docs/model.md measures both). The first stage learns the modes apart with the
#: most likely mode's ADE in the loss; the second ends them apart (the end point in the winner's
#: error) and keeps lone cruising cars at their speed; the third, short and slow, weighs the most
#: likely mode twice.
MODE_STAGES = (
    {"epochs": 4, "lr": 1e-3, "top_mode_weight": 1.0, "endpoint_weight": 0.0,
     "cruise_share": 0.0},
    {"epochs": 3, "lr": 5e-4, "top_mode_weight": 1.0, "endpoint_weight": 1.0,
     "cruise_share": 0.05},
    {"epochs": 1, "lr": 1.25e-4, "top_mode_weight": 2.0, "endpoint_weight": 1.0,
     "cruise_share": 0.05},
)


def stage_path(out: Path, stage: str) -> Path:
    """Return where a staged training keeps a stage's checkpoint: beside ``out``, named by it."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{stage}{out.suffix}")


def train_in_stages(data: Path, out: Path, config: ModelConfig | None, epochs: int | None,
                    init: Path | None = None, lr: float = LEARNING_RATE,
                    modes: int | None = None, mode_decoder: str | None = None,
                    **common) -> dict:
    """
    Train a K-mode model as ``MODE_STAGES`` say: one path, then the mode stages, then calibrate.

    From scratch (``config`` of K > 1, ``init`` None) the one path trains first for ``epochs``
    at ``lr`` into ``stage_path(out, "one_path")``: it is a single-path model trained on the
    same data, the one to compare the modes with. From ``init``, a single-path checkpoint, the
    stages start from it (``modes`` K). Each stage is one ``train`` call, as the same commands
    run by hand would be (so it is reproduced by them), into ``stage_path(out, "stageN")``; the
    last writes ``out``. ``common``: ``train``'s other arguments, the same for every stage.
    """
    stages, joined = [], join_process_group(common.get("device", "cpu"))
    if init is None:
        init = stage_path(out, "one_path")
        stages.append(train(data, init, replace(config, modes=1), epochs, init=None, lr=lr,
                            **common))
        modes, mode_decoder = config.modes, config.mode_decoder
    for number, stage in enumerate(MODE_STAGES, start=1):
        settings = dict(stage)
        stage_epochs, stage_lr = settings.pop("epochs"), settings.pop("lr")
        target = out if number == len(MODE_STAGES) else stage_path(out, f"stage{number}")
        widening = number == 1
        stages.append(train(data, target, None, stage_epochs, init=init, lr=stage_lr,
                            modes=modes if widening else None,
                            mode_decoder=mode_decoder if widening else None,
                            **settings, **common))
        if not Path(target).is_file():
            raise RecogError(f"stage {number} of the K-mode training wrote no checkpoint "
                             f"({target}): its validation ADE was never finite")
        init = target
    leave_process_group(joined)
    return {**stages[-1], "stages": stages}


ARCHITECTURE = {"variant": "GH", "rnn": "gru", "gnn": "gat", "inputs": "d4", "th": None,
                "output": "cv_offset"}  # flags and their defaults; with --init the checkpoint's


MODE_LOSS_FLAGS = ("top_mode_weight", "endpoint_weight", "cruise_share")


def mode_schedule(args) -> str:
    """
    Say how ``recog train`` trains: ``staged`` (``MODE_STAGES``) or ``one`` (a single stage).

    Staged is the default where a K > 1 model is made, from scratch or from a single-path
    ``--init``; a K-mode ``--init`` is fine-tuned in one stage. Flags the staged schedule sets
    itself (the mode loss per stage, and with ``--init`` the epochs and learning rate that the
    one-path stage would use) are refused rather than ignored.
    """
    from ..model.checkpoint import load_checkpoint
    start_modes = load_checkpoint(args.init)[0].config.modes if args.init is not None else 1
    makes_modes = (args.modes or start_modes) > 1 and start_modes == 1
    schedule = args.mode_schedule or ("staged" if makes_modes else "one")
    if schedule == "one":
        return schedule
    if not makes_modes:
        raise RecogError("--mode-schedule staged makes a K-mode model from one path: give "
                         "--modes K > 1" + (f" and a single-path --init, not {args.init}"
                                            if start_modes > 1 else ""))
    unused = [name for name in MODE_LOSS_FLAGS if getattr(args, name) is not None]
    if args.init is not None:
        unused += [name for name in ("epochs", "lr") if getattr(args, name) is not None]
    if unused:
        flags = ", ".join("--" + name.replace("_", "-") for name in unused)
        raise RecogError(f"the staged K-mode schedule sets {flags} itself (MODE_STAGES, "
                         f"docs/interface.md); drop them, or pass --mode-schedule one")
    return schedule
