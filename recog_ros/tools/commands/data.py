"""``recog synth``, ``mirror``, ``bag``, ``dataset``, ``plot``: scenes, bags and sample caches."""
from __future__ import annotations

import json
from pathlib import Path

from ...common.errors import RecogError


def _cmd_bag(args) -> int:
    from ...data.bag import bag_summary, write_scene_bag
    from ...data.interaction import InteractionRoot, read_lanelet_map, read_track_csv
    from ...data.raster import MapRaster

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


def add_bag(sub):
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

    from ...data.synth import generate_scene
    for seed in tqdm(args.seed, desc=f"synth {args.family}", unit="scene",
                     disable=len(args.seed) < 2):
        print(json.dumps(generate_scene(args.family, seed, args.minutes, args.out,
                                        args.demand_factor)))
    return 0


def add_synth(sub):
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
    from ...data.interaction import InteractionRoot, read_lanelet_map, read_track_csv
    from ...data.raster import MapRaster
    from ..plotting import plot_scene

    if args.summaries:
        from ..plotting import plot_learning_curve
        print(plot_learning_curve(args.summaries, args.out))
        return 0
    if args.scene:
        root = InteractionRoot(args.root)
        tracks = read_track_csv(root.track_file(args.scene, args.file))
        raster = MapRaster.from_lanelet_map(read_lanelet_map(root.map_path(args.scene)))
        print(plot_scene(tracks, raster, args.out,
                         title=f"{args.scene} vehicle_tracks_{args.file:03d}"))
        return 0
    from ..plotting import plot_predictions
    print(plot_predictions(args.data, args.checkpoint, args.out, args.samples))
    return 0


def add_plot(sub):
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


def _cmd_dataset(args) -> int:
    from ...learning.samples import build_samples
    samples = build_samples(args.root, args.scenarios, args.th, args.tf, args.stride, args.split)
    samples.save(args.out)
    print(json.dumps({"out": str(args.out), "samples": len(samples),
                      "neighbours": int(samples.neighbour_offsets[-1]),
                      "scenarios": samples.scenarios}))
    return 0


def add_dataset(sub):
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


def _cmd_mirror(args) -> int:
    from ...data.interaction.mirror import mirror_root
    for line in mirror_root(args.root, args.out, args.scenario):
        print(json.dumps(line))
    return 0


def add_mirror(sub):
    p = sub.add_parser("mirror", help="an INTERACTION root as recorded where traffic keeps left")
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--scenario", nargs="+", help="default: every scenario")
    p.add_argument("--out", required=True, type=Path, help="root to write the mirrored copy to")
    p.set_defaults(func=_cmd_mirror)
