"""``recog demo``, ``replay``, ``bench``, ``soak``, ``params``: the node run, timed, configured."""
from __future__ import annotations

import json
from pathlib import Path
import sys


def _cmd_demo(args) -> int:
    from ..demo import run_demo
    return run_demo(args.bag, args.out, args.rate, args.checkpoint, not args.frozen,
                    args.adaptation_dir)


def add_demo(sub):
    p = sub.add_parser("demo", help="the README's main job on a bundled bag: summary and picture")
    p.add_argument("--bag", type=Path, default=Path("bags/sumo_roundabout_s100"))
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--rate", type=float, default=2.0, help="replay speed")
    p.add_argument("--checkpoint", help="default: the packaged model")
    p.add_argument("--frozen", action="store_true",
                   help="adaptation:=false (by default the node learns, from a fresh site)")
    p.add_argument("--adaptation-dir", type=Path,
                   help="learn in this adaptation_dir as it is (sites learnt before give a "
                        "new one its prior); default OUT/adaptation, emptied first")
    p.set_defaults(func=_cmd_demo)


def _cmd_replay(args) -> int:
    from ...ros.replay import replay
    count = replay(args.bag, args.rate, args.loop, args.start, args.wait)
    print(json.dumps({"bag": str(args.bag), "published": count}))
    return 0


def add_replay(sub):
    p = sub.add_parser("replay", help="publish a bag's topics (recorded QoS, raw CDR, /clock)")
    p.add_argument("bag", type=Path)
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--start", type=float, default=0.0, help="skip this many seconds")
    p.add_argument("--wait", type=float, default=1.0, help="seconds to wait for subscribers first")
    p.set_defaults(func=_cmd_replay)


def _cmd_params(args) -> int:
    from ...predictor.parameters import yaml_text
    if args.out is None:
        print(yaml_text(), end="")
    else:
        args.out.write_text(yaml_text())
        print(args.out)
    return 0


def add_params(sub):
    p = sub.add_parser("params",
                       help="the node's parameters with defaults, as a --params-file YAML")
    p.add_argument("--out", type=Path,
                   help="file to write (config/predictor.param.yaml); default: print")
    p.set_defaults(func=_cmd_params)


def _cmd_bench(args) -> int:
    from ..bench import format_table, run_bench
    counts = [int(v) for v in args.vehicles.split(",")]
    result = run_bench(counts, args.ticks, args.device, args.checkpoint, args.naive_ticks,
                       args.json, args.compare_reference, args.inference_threads, args.engine,
                       tuple(e for e in args.compare_engines.split(",") if e), args.adapt,
                       tuple(args.compare_modes), args.choice)
    print(format_table(result))
    return 0


def add_bench(sub):
    from ...accel.engines import ENGINES
    p = sub.add_parser("bench",
                       help="tick latency under load (batched vs per-target) and eval throughput")
    p.add_argument("--vehicles", default="10,50,100,200", help="comma-separated vehicle counts")
    p.add_argument("--ticks", type=int, default=50)
    p.add_argument("--naive-ticks", type=int, default=3,
                   help="ticks of the per-target implementation")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--checkpoint", type=Path, help="default: the packaged model")
    p.add_argument("--json", type=Path)
    p.add_argument("--inference-threads", type=int, default=0,
                   help="threads running the model, one shard of the targets each (the node's "
                        "parameter); "
                        "0 = one per core, at most 4")
    p.add_argument("--engine", default="auto", choices=ENGINES + ("auto",),
                   help="the main table's engine (the node's parameter)")
    p.add_argument("--compare-engines", default="",
                   help="comma-separated engines timed side by side, tick by tick, against the "
                        "FP32 reference, e.g. " + ",".join(ENGINES))
    p.add_argument("--compare-reference", action="store_true",
                   help="also time the same ticks with the plain nn.GRU / BatchNorm forward (no "
                        "inference paths) "
                        "and, with several inference threads, as one forward pass at torch's "
                        "default threads")
    p.add_argument("--adapt", action="store_true",
                   help="also time the ticks while the adaptation worker trains, taking turns "
                        "with ticks while it is stopped")
    p.add_argument("--choice", action="store_true",
                   help="also time the ticks with the live model choice on (the packaged GR in "
                        "the shadow), taking turns with ticks with it off")
    p.add_argument("--compare-modes", type=Path, nargs="+", default=[], metavar="CHECKPOINT",
                   help="K-mode checkpoints timed on the same ticks, taking turns with "
                        "--checkpoint's: a column per K, p95 against the first")
    p.set_defaults(func=_cmd_bench)


def _cmd_soak(args) -> int:
    from ...ros.soak import format_summary, run_soak
    summary = run_soak(args.minutes, args.seed, args.bag, args.checkpoint)
    print(format_summary(summary))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(format_summary(summary) + "\n")
    if not summary["ok"]:
        failed = [name for name, ok in summary["checks"].items() if not ok]
        print(f"recog soak: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def add_soak(sub):
    from ...ros.soak import BUNDLED_BAG
    p = sub.add_parser("soak", help="run the node live on faulty input for minutes, then check "
                                    "that it is alive and predicted every cycle")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bag", type=Path, default=BUNDLED_BAG)
    p.add_argument("--checkpoint", help="default: the packaged model")
    p.add_argument("--json", type=Path, help="also write the summary here")
    p.set_defaults(func=_cmd_soak)
