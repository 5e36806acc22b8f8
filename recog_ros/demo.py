"""The README's main job: a bundled bag, summarised, with a picture."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .bag import bag_summary, read_bag
from .plotting import plot_scene


def run_demo(bag: Path, out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    summary = bag_summary(bag)
    tracks, raster = read_bag(bag)
    summary["vehicles"] = int(np.unique(tracks.track_id).size)
    summary["objects_per_frame_mean"] = round(len(tracks) / max(np.unique(tracks.frame_id).size, 1), 1)
    picture = plot_scene(tracks, raster, out / "scene.png", title=f"{bag.name}: tracks over the map")
    summary["picture"] = str(picture)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0
