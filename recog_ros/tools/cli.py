"""
``recog``: one command line with a subcommand per pipeline step.

Every failure the core can name (a RecogError) is printed as ``recog <cmd>: error: ...`` and
exits with status 2; nothing is dropped silently.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys

from ..common.errors import RecogError


def _cmd_bag(args) -> int:
    from ..data.bag import bag_summary, write_scene_bag
    from ..data.interaction import InteractionRoot, read_lanelet_map, read_track_csv
    from ..data.raster import MapRaster

    root = InteractionRoot(args.root)
    if root.layout == "v1.x":
        if args.file is None:
            raise RecogError("--file N is required for a v1.x root (vehicle_tracks_NNN.csv)")
        tracks = read_track_csv(root.track_file(args.scenario, args.file))
    else:
        if args.case is None:
            raise RecogError("--case N (and --split) is required for a v1.2 root")
        recordings = {rec.case_id: t for rec,
                      t in root.load(args.scenario) if rec.split == args.split}
        if args.case not in recordings:
            raise RecogError(f"{args.scenario} {args.split}: no case {args.case}")
        tracks = recordings[args.case]
    raster = MapRaster.from_lanelet_map(read_lanelet_map(root.map_path(args.scenario)))
    summary = write_scene_bag(tracks, raster, args.out, args.start, args.duration)
    summary["bag"] = bag_summary(args.out)
    print(json.dumps(summary, indent=2))
    return 0


def _add_bag(sub):
    p = sub.add_parser("bag", help="write a rosbag2 MCAP bag of one INTERACTION recording")
    p.add_argument("--root", required=True, help="INTERACTION root (v1.x or v1.2 layout)")
    p.add_argument("--scenario", required=True)
    p.add_argument("--file", type=int, help="v1.x: the NNN of vehicle_tracks_NNN.csv")
    p.add_argument("--case", type=int, help="v1.2: the case_id")
    p.add_argument("--split", default="train", choices=("train", "val"), help="v1.2: which CSV")
    p.add_argument("--start", type=float, help="seconds after the recording's first frame")
    p.add_argument("--duration", type=float, help="seconds to keep")
    p.add_argument("--out", required=True, type=Path, help="bag folder to create")
    p.set_defaults(func=_cmd_bag)


def _cmd_synth(args) -> int:
    from tqdm import tqdm

    from ..data.synth import generate_scene
    for seed in tqdm(args.seed, desc=f"synth {args.family}", unit="scene",
                     disable=len(args.seed) < 2):
        print(json.dumps(generate_scene(args.family, seed, args.minutes, args.out,
                                        args.demand_factor)))
    return 0


def _add_synth(sub):
    p = sub.add_parser("synth", help="simulate INTERACTION-format scenes with SUMO")
    p.add_argument("--family", required=True, choices=("roundabout", "intersection", "merge"))
    p.add_argument("--seed", type=int, nargs="+", default=[0], help="one scene per seed")
    p.add_argument("--minutes", type=float, default=2.0,
                   help="recorded minutes (after 60 s warm-up)")
    p.add_argument("--demand-factor", type=float, default=1.0,
                   help="times the calibrated demand: above 1 the entries queue (stop and go)")
    p.add_argument("--out", required=True, type=Path, help="INTERACTION root to write into")
    p.set_defaults(func=_cmd_synth)


def _cmd_plot(args) -> int:
    from ..data.interaction import InteractionRoot, read_lanelet_map, read_track_csv
    from ..data.raster import MapRaster
    from .plotting import plot_scene

    if args.summaries:
        from .plotting import plot_learning_curve
        print(plot_learning_curve(args.summaries, args.out))
        return 0
    if args.scene:
        root = InteractionRoot(args.root)
        tracks = read_track_csv(root.track_file(args.scene, args.file))
        raster = MapRaster.from_lanelet_map(read_lanelet_map(root.map_path(args.scene)))
        print(plot_scene(tracks, raster, args.out,
                         title=f"{args.scene} vehicle_tracks_{args.file:03d}"))
        return 0
    from .plotting import plot_predictions
    print(plot_predictions(args.data, args.checkpoint, args.out, args.samples))
    return 0


def _add_plot(sub):
    p = sub.add_parser("plot",
                       help="PNG of a scene (--scene) or of predictions on samples (--data)")
    p.add_argument("--root", type=Path, help="INTERACTION root (with --scene)")
    p.add_argument("--scene", help="scenario name: draw its map with the tracks of --file")
    p.add_argument("--file", type=int, default=0)
    p.add_argument("--data", type=Path, help="sample cache of `recog dataset` (predictions mode)")
    p.add_argument("--checkpoint", type=Path, help="default: the packaged model")
    p.add_argument("--samples", type=int, default=6, help="how many samples to draw")
    p.add_argument("--summaries", type=Path, nargs="+",
                   help="summary.json files of `recog demo` runs: realized ADE by minute")
    p.add_argument("--out", required=True, type=Path, help="PNG to write")
    p.set_defaults(func=_cmd_plot)


def _cmd_demo(args) -> int:
    from .demo import run_demo
    return run_demo(args.bag, args.out, args.rate, args.checkpoint, not args.frozen,
                    args.adaptation_dir)


def _add_demo(sub):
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


def _cmd_dataset(args) -> int:
    from ..learning.samples import build_samples
    samples = build_samples(args.root, args.scenarios, args.th, args.tf, args.stride, args.split)
    samples.save(args.out)
    print(json.dumps({"out": str(args.out), "samples": len(samples),
                      "neighbours": int(samples.neighbour_offsets[-1]),
                      "scenarios": samples.scenarios}))
    return 0


def _add_dataset(sub):
    p = sub.add_parser("dataset",
                       help="cache target-centred training samples of an INTERACTION root")
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--scenarios", nargs="+", help="default: every scenario of the root")
    p.add_argument("--th", type=int, default=30, help="history frames (t included)")
    p.add_argument("--tf", type=int, default=50, help="future frames")
    p.add_argument("--stride", type=float, default=1.0,
                   help="seconds between anchor frames (0.1 = enlarged set)")
    p.add_argument("--split", default="all", choices=("train", "val", "all"))
    p.add_argument("--out", required=True, type=Path)
    p.set_defaults(func=_cmd_dataset)


ARCHITECTURE = {"variant": "GH", "rnn": "gru", "gnn": "gat", "inputs": "d4", "th": None,
                "output": "cv_offset"}  # flags and their defaults; with --init the checkpoint's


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
    from ..learning.samples import SampleSet
    from ..learning.train import LEARNING_RATE, train, train_in_stages
    from ..model.network import ModelConfig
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


def _add_train(sub):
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
                        "path for --epochs, then the mode stages of learning.train.MODE_STAGES, "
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


def _cmd_adapt(args) -> int:
    from ..learning import adaptation
    if args.prior_from is not None:
        return _adapt_prior(args)
    if (args.bag is None) == (args.root is None):
        raise RecogError("give the recordings with --bag BAG or with --root ROOT [--scenario ...]")
    if args.bag is not None and args.scenario:
        raise RecogError("--scenario names scenarios of a --root; a bag is one recording")
    recordings = (adaptation.bag_recordings(args.bag) if args.bag is not None
                  else adaptation.root_recordings(args.root, args.scenario))
    report = adaptation.adapt(recordings, args.out, args.init, args.epochs, args.lr,
                              args.batch_size, args.seed, args.stride, args.held_out)
    _print_report(report, args.json)
    print(f"held-out ADE: constant velocity {report['held_out_cv_ade_m']:.3f} m, before "
          f"{report['held_out_ade_before_m']:.3f} m, after {report['held_out_ade_after_m']:.3f} m "
          f"({report['samples']['held_out']} samples; epoch {report['chosen_epoch']} kept)")
    _print_calibration_error(report, "held_out", "held-out ")
    if report.get("calibration"):
        fit = report["calibration"]
        print(f"temperature fitted on the validation slice: {fit['temperature_before']:.3f} -> "
              f"{fit['temperature']:.3f} (validation calibration error {fit['ece_before']:.3f}"
              f" -> {fit['ece_after']:.3f}), " + ("kept" if fit["kept"] else "not kept"))
    return 0


def _print_report(report: dict, json_path: Path | None) -> None:
    """Print a ``recog adapt`` report as JSON, and write it to ``--json`` if given."""
    text = json.dumps(report, indent=2)
    if json_path:
        json_path.write_text(text + "\n")
    print(text)


def _print_calibration_error(report: dict, part: str, label: str) -> None:
    """Print the top mode's calibration error on ``part`` before and after (K-mode models)."""
    if f"{part}_ece_before" in report:
        print(f"{label}calibration error of the top mode: before "
              f"{report[f'{part}_ece_before']:.3f}, after {report[f'{part}_ece_after']:.3f}")


def _adapt_prior(args) -> int:
    """``recog adapt --prior-from``: the node's prior, built offline from many sites."""
    from ..learning import adaptation
    from ..learning.train import rank_and_world
    if args.bag is not None:
        raise RecogError("--prior-from pools adaptation_dirs and --root recordings; not a bag")
    recordings = (adaptation.root_recordings(args.root, args.scenario) if args.root is not None
                  else [])
    report = adaptation.adapt_prior(args.prior_from, recordings, args.out, args.init, args.lr,
                                    args.seed, args.stride)
    if rank_and_world()[0] != 0:  # under torchrun rank 0 reports
        return 0 if report["refused"] is None else 1
    _print_report(report, args.json)
    print(f"prior of {len(report['sources'])} sources: validation ADE constant velocity "
          f"{report['validation_cv_ade_m']:.3f} m, before {report['validation_ade_before_m']:.3f}"
          f" m, after {report['validation_ade_after_m']:.3f} m "
          f"({report['samples']['validation']} samples)")
    _print_calibration_error(report, "validation", "")
    if report["refused"] is not None:
        print(f"refused by the gate ({report['refused']}): {args.out} not written",
              file=sys.stderr)
        return 1
    return 0


def _add_adapt(sub):
    from ..learning import adaptation
    p = sub.add_parser("adapt", help="fine-tune a site model on a site's own recordings")
    p.add_argument("--bag", type=Path, help="a bag of the node's topics (tracks, map)")
    p.add_argument("--root", type=Path, help="an INTERACTION root")
    p.add_argument("--prior-from", nargs="*", type=Path, metavar="ADAPTATION_DIR",
                   help="build the node's prior instead: the sites of these adaptation_dirs "
                        "(of several nodes or vehicles) pooled with the --root recordings, if "
                        "any; --out is written only if it passes the live gate")
    p.add_argument("--scenario", nargs="+", help="with --root: the site(s); default: all")
    p.add_argument("--init", type=Path,
                   help="checkpoint to start from (default: the packaged model; the no-map one "
                        "for a bag without a map)")
    p.add_argument("--epochs", type=int, default=adaptation.EPOCHS)
    p.add_argument("--lr", type=float, default=adaptation.LEARNING_RATE)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--stride", type=float, default=adaptation.STRIDE_S,
                   help="seconds between anchor frames")
    p.add_argument("--held-out", type=float, default=adaptation.HELD_OUT_SHARE,
                   help="share of each recording, its last part in time, scored and never "
                        "trained on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, help="also write the report here")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write")
    p.set_defaults(func=_cmd_adapt)


def _cmd_mirror(args) -> int:
    from ..data.interaction.mirror import mirror_root
    for line in mirror_root(args.root, args.out, args.scenario):
        print(json.dumps(line))
    return 0


def _add_mirror(sub):
    p = sub.add_parser("mirror", help="an INTERACTION root as recorded where traffic keeps left")
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--scenario", nargs="+", help="default: every scenario")
    p.add_argument("--out", required=True, type=Path, help="root to write the mirrored copy to")
    p.set_defaults(func=_cmd_mirror)


def _cmd_eval(args) -> int:
    from ..learning.evaluate import evaluate, write_tables
    rows = evaluate(args.data, args.checkpoint or [None], args.device)
    print(write_tables(rows, args.out, args.json), end="")
    return 0


def _add_eval(sub):
    p = sub.add_parser("eval",
                       help="DE@1..5 s, ADE, FDE per scenario; constant velocity always included")
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--checkpoint", nargs="+", type=Path, help="default: the packaged model")
    p.add_argument("--out", type=Path, help="prefix of the .md and .csv tables")
    p.add_argument("--json", type=Path)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.set_defaults(func=_cmd_eval)


def _cmd_calibrate(args) -> int:
    from ..learning.samples import SampleSet
    from ..learning.train import calibrate_checkpoint
    record = calibrate_checkpoint(args.checkpoint, SampleSet.load(args.data), args.device,
                                  args.out, data=str(args.data))
    print(json.dumps({"checkpoint": str(args.out), **record}))
    return 0


def _add_calibrate(sub):
    p = sub.add_parser("calibrate", help="fit a K > 1 model's temperature on held-out samples")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--data", required=True, type=Path,
                   help="sample cache the model did not train on")
    p.add_argument("--out", required=True, type=Path,
                   help="checkpoint to write (may be --checkpoint itself)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.set_defaults(func=_cmd_calibrate)


def _cmd_replay(args) -> int:
    from ..ros.replay import replay
    count = replay(args.bag, args.rate, args.loop, args.start, args.wait)
    print(json.dumps({"bag": str(args.bag), "published": count}))
    return 0


def _add_replay(sub):
    p = sub.add_parser("replay", help="publish a bag's topics (recorded QoS, raw CDR, /clock)")
    p.add_argument("bag", type=Path)
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--start", type=float, default=0.0, help="skip this many seconds")
    p.add_argument("--wait", type=float, default=1.0, help="seconds to wait for subscribers first")
    p.set_defaults(func=_cmd_replay)


def _cmd_params(args) -> int:
    from ..predictor.parameters import yaml_text
    if args.out is None:
        print(yaml_text(), end="")
    else:
        args.out.write_text(yaml_text())
        print(args.out)
    return 0


def _add_params(sub):
    p = sub.add_parser("params",
                       help="the node's parameters with defaults, as a --params-file YAML")
    p.add_argument("--out", type=Path,
                   help="file to write (config/predictor.param.yaml); default: print")
    p.set_defaults(func=_cmd_params)


def _cmd_sites(args) -> int:
    from ..common.sites import adaptation_root, folder_bytes, Priors, SiteFolder, sites
    if args.pin or args.unpin:
        site = SiteFolder(args.dir, (args.pin or [args.unpin])[0])
        if not (site.path / "site.json").is_file():
            raise RecogError(f"{args.dir}: no site {site.site} (`recog sites {args.dir}` lists "
                             "them)")
        try:
            site.pin(int(args.pin[1]) if args.pin else None)
        except (KeyError, ValueError) as error:
            raise RecogError(f"{args.dir}: {error}") from None
    print(json.dumps({"sites": [site_report(site) for site in sites(args.dir)],
                      "priors": [prior_report(prior) for prior in Priors(args.dir).kept()],
                      "folder_bytes": folder_bytes(adaptation_root(str(args.dir)))}, indent=2))
    return 0


def site_report(site) -> dict:
    """Report one site for ``recog sites``: its map, models, pin and stored samples."""
    import numpy as np
    stored, unreadable = 0, []
    for part in site.store_parts():
        try:
            with np.load(part) as arrays:
                stored += int(arrays["target_hist"].shape[0])
        except (OSError, ValueError, KeyError):
            unreadable.append(part.name)  # named, not fatal: the worker skips it too
    return {"site": site.site, "map": site.info().get("map", ""), "pinned": site.pinned(),
            "resumes": getattr(site.resume(), "number", None), "stored_samples": stored,
            "stored_bytes": site.store_bytes(), "unreadable_store_parts": unreadable,
            "raster_kept": site.raster_path.is_file(),
            "models": [{"model": m.number, "path": str(m.path),
                        **{k: m.summary.get(k) for k in (
                            "written_unix_s", "samples", "validation_ade_before_m",
                            "validation_ade_after_m", "reference_ade_m",
                            "reference_base_ade_m")}} for m in site.models()]}


def prior_report(prior) -> dict:
    """Report one prior for ``recog sites``: the sites it was built from and its figures."""
    return {"prior": prior.number, "path": str(prior.path),
            **{k: prior.summary.get(k) for k in (
                "sources", "used", "base", "train_samples", "validation_samples",
                "validation_ade_before_m", "validation_ade_after_m", "reference_ade_m",
                "reference_base_ade_m", "written_unix_s")}}


def _add_sites(sub):
    p = sub.add_parser("sites", help="the sites live adaptation learnt, their models and pins, "
                                     "and the priors built from them")
    p.add_argument("dir", type=Path, help="the node's adaptation_dir")
    p.add_argument("--pin", nargs=2, metavar=("SITE", "MODEL"),
                   help="resume model MODEL (its number) at SITE from now on")
    p.add_argument("--unpin", metavar="SITE", help="resume SITE's newest model again")
    p.set_defaults(func=_cmd_sites)


def _cmd_bench(args) -> int:
    from .bench import format_table, run_bench
    counts = [int(v) for v in args.vehicles.split(",")]
    result = run_bench(counts, args.ticks, args.device, args.checkpoint, args.naive_ticks,
                       args.json, args.compare_reference, args.inference_threads, args.engine,
                       tuple(e for e in args.compare_engines.split(",") if e), args.adapt,
                       tuple(args.compare_modes), args.choice)
    print(format_table(result))
    return 0


def _add_bench(sub):
    from ..accel.engines import ENGINES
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
    from ..ros.soak import format_summary, run_soak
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


def _add_soak(sub):
    from ..ros.soak import BUNDLED_BAG
    p = sub.add_parser("soak", help="run the node live on faulty input for minutes, then check "
                                    "that it is alive and predicted every cycle")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bag", type=Path, default=BUNDLED_BAG)
    p.add_argument("--checkpoint", help="default: the packaged model")
    p.add_argument("--json", type=Path, help="also write the summary here")
    p.set_defaults(func=_cmd_soak)


_PARSERS = [_add_synth, _add_mirror, _add_bag, _add_plot, _add_dataset, _add_train,
            _add_adapt, _add_sites, _add_eval, _add_calibrate, _add_replay,
            _add_demo, _add_bench, _add_soak, _add_params]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="recog", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for adder in _PARSERS:
        adder(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RecogError as error:
        print(f"recog {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"recog {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
