"""``recog adapt`` and ``recog sites``: site models and priors offline, and what a node learnt."""
from __future__ import annotations

import json
from pathlib import Path
import sys

from ...common.errors import RecogError


def _cmd_adapt(args) -> int:
    from ...learning import adaptation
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
    from ...learning import adaptation
    from ...learning.distributed import rank_and_world
    from ...learning.offline_prior import adapt_prior
    if args.bag is not None:
        raise RecogError("--prior-from pools adaptation_dirs and --root recordings; not a bag")
    recordings = (adaptation.root_recordings(args.root, args.scenario) if args.root is not None
                  else [])
    report = adapt_prior(args.prior_from, recordings, args.out, args.init, args.lr, args.seed,
                         args.stride)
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


def add_adapt(sub):
    from ...learning import adaptation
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


def _cmd_sites(args) -> int:
    from ...live.disk import folder_bytes
    from ...live.priors import Priors
    from ...live.sites import adaptation_root, SiteFolder, sites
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


def add_sites(sub):
    p = sub.add_parser("sites", help="the sites live adaptation learnt, their models and pins, "
                                     "and the priors built from them")
    p.add_argument("dir", type=Path, help="the node's adaptation_dir")
    p.add_argument("--pin", nargs=2, metavar=("SITE", "MODEL"),
                   help="resume model MODEL (its number) at SITE from now on")
    p.add_argument("--unpin", metavar="SITE", help="resume SITE's newest model again")
    p.set_defaults(func=_cmd_sites)
