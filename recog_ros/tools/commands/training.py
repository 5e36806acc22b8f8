"""``recog train``, ``eval``, ``calibrate``: models from sample caches, and their scores."""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ...common.errors import RecogError


def mode_count(text: str) -> int:
    """Read ``--modes``: a whole number of at least 1 (argparse names the flag on error)."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number of at least 1, got {text!r}")
    return value


def _cmd_train(args) -> int:
    from ...learning.samples import SampleSet
    from ...learning.stages import ARCHITECTURE, mode_schedule, train_in_stages
    from ...learning.train import LEARNING_RATE, train
    from ...model.network import ModelConfig
    given = [name for name in ARCHITECTURE if getattr(args, name) is not None]
    if args.init is not None and given:
        flags = ", ".join(f"--{name}" for name in given)
        raise RecogError(f"--init {args.init}: the architecture, Th and Tf come from the "
                         f"checkpoint; drop {flags}")
    config = None
    if args.init is None:
        chosen = {name: getattr(args, name) or default for name, default in ARCHITECTURE.items()}
        samples = SampleSet.load(args.data)
        chosen["th"] = chosen["th"] or samples.th
        config = ModelConfig(**chosen, tf=samples.tf, modes=args.modes or 1,
                             mode_decoder=args.mode_decoder or "heads")
    common = {"batch_size": args.batch_size, "val": args.val, "seed": args.seed,
              "device": args.device, "max_samples": args.max_samples,
              "map_dropout": args.map_dropout, "neighbour_dropout": args.neighbour_dropout,
              "standing_share": args.standing_share}
    epochs = args.epochs or 10
    if mode_schedule(args) == "staged":
        result = train_in_stages(args.data, args.out, config, epochs,
                                 init=args.init, lr=args.lr or LEARNING_RATE, modes=args.modes,
                                 mode_decoder=args.mode_decoder, **common)
    else:
        result = train(args.data, args.out, config, epochs, init=args.init,
                       lr=args.lr or LEARNING_RATE, modes=args.modes,
                       mode_decoder=args.mode_decoder, top_mode_weight=args.top_mode_weight,
                       endpoint_weight=args.endpoint_weight, cruise_share=args.cruise_share,
                       **common)
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 speaks for all
        print(json.dumps({"checkpoint": str(args.out), **result}))
    return 0


def add_train(sub):
    p = sub.add_parser("train", help="train a ReCoG variant (torchrun-aware)")
    p.add_argument("--data", required=True, type=Path, help="sample cache of `recog dataset`")
    p.add_argument("--val", type=Path, help="validation cache; default: hold out whole recordings")
    p.add_argument("--init", type=Path,
                   help="fine-tune this checkpoint (its architecture, Th and Tf) instead of "
                        "training from scratch")
    p.add_argument("--variant", choices=("R", "GR", "GH"), help="default GH")
    p.add_argument("--rnn", choices=("gru", "lstm"), help="default gru")
    p.add_argument("--gnn", choices=("gat", "gcn"), help="default gat")
    p.add_argument("--inputs", choices=("d2", "d4", "d5"), help="default d4")
    p.add_argument("--th", type=int, help="history frames used (default: the cache's Th)")
    p.add_argument("--output", choices=("positions", "cv_offset"),
                   help="what the decoder emits: the path, or its offset from constant velocity "
                        "(default cv_offset)")
    p.add_argument("--modes", type=mode_count,
                   help="futures per target, K (default 1: one path); with --init of a "
                        "single-mode checkpoint, a K-mode model starts from it")
    p.add_argument("--mode-decoder", choices=("heads", "embedding"),  # network.MODE_DECODERS
                   help="how K > 1 modes are decoded: heads (one decoder run, K outputs per "
                        "step; default) or embedding (a mode embedding, K x B decoder rows)")
    p.add_argument("--top-mode-weight", type=float,
                   help="K > 1: weight of the most likely mode's ADE in the loss, beside the "
                        "best mode's (winner-takes-all) and the scores' cross-entropy (default "
                        "1)")
    p.add_argument("--endpoint-weight", type=float,
                   help="K > 1: weight of a mode's final displacement beside its ADE in the "
                        "winner's error, so that modes end apart (default 1)")
    p.add_argument("--cruise-share", type=float,
                   help="share of training targets made a lone car cruising a straight road "
                        "(default 0.05 for K > 1, 0 for one path)")
    p.add_argument("--map-dropout", type=float, default=0.15,
                   help="share of training map patches blanked (GH)")
    p.add_argument("--neighbour-dropout", type=float, default=0.1,
                   help="share of training targets whose neighbours are all removed")
    p.add_argument("--standing-share", type=float, default=0.02,
                   help="share of training targets made a lone car that stood and stays")
    p.add_argument("--mode-schedule", choices=("staged", "one"),
                   help="K > 1: staged (default from scratch or a single-path --init): one "
                        "path for --epochs, then the mode stages of learning.stages.MODE_STAGES, "
                        "each stage's checkpoint kept beside --out; one: a single stage of "
                        "--epochs with the mode flags (default when --init has K modes)")
    p.add_argument("--epochs", type=int, help="epochs (default 10; staged: of the one path)")
    p.add_argument("--lr", type=float, help="Adam's first learning rate (default 1e-3)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--max-samples", type=int, help="train on a random subset of this size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write")
    p.set_defaults(func=_cmd_train)


def _cmd_eval(args) -> int:
    from ...learning.evaluate import evaluate, write_tables
    rows = evaluate(args.data, args.checkpoint or [None], args.device)
    print(write_tables(rows, args.out, args.json), end="")
    return 0


def add_eval(sub):
    p = sub.add_parser("eval",
                       help="DE@1..5 s, ADE, FDE per scenario; constant velocity always included")
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--checkpoint", nargs="+", type=Path, help="default: the packaged model")
    p.add_argument("--out", type=Path, help="prefix of the .md and .csv tables")
    p.add_argument("--json", type=Path)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.set_defaults(func=_cmd_eval)


def _cmd_calibrate(args) -> int:
    from ...learning.samples import SampleSet
    from ...learning.train import calibrate_checkpoint
    record = calibrate_checkpoint(args.checkpoint, SampleSet.load(args.data), args.device,
                                  args.out, data=str(args.data))
    print(json.dumps({"checkpoint": str(args.out), **record}))
    return 0


def add_calibrate(sub):
    p = sub.add_parser("calibrate", help="fit a K > 1 model's temperature on held-out samples")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--data", required=True, type=Path,
                   help="sample cache the model did not train on")
    p.add_argument("--out", required=True, type=Path,
                   help="checkpoint to write (may be --checkpoint itself)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.set_defaults(func=_cmd_calibrate)
