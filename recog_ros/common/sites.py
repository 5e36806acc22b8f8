"""
One folder per site under ``adaptation_dir``: the models accepted there, and its samples.

A site is identified by its map: :func:`map_digest` of the raster the node predicts with, the
same whether the map came as ``map_file`` or on ``/map``. Without a map the node adapts its
no-map model in the folder :data:`NO_MAP_SITE`. Layout (docs/interface.md):

    <adaptation_dir>/<site>/site.json          the site: its digest, where its map came from
    <adaptation_dir>/<site>/models/NNNN.pt     accepted models, numbered; the newest KEEP kept
    <adaptation_dir>/<site>/models/NNNN.json   each one's summary (site, samples, time,
                                                validation and reference figures)
    <adaptation_dir>/<site>/pinned             a model's number: the site resumes that one
    <adaptation_dir>/<site>/store/NNNNNNNN.npz  the sample store, part by part

Every file is written beside its place and renamed into it: a reader sees the old file or the
new one, never half of one. Both the node and the worker use this module (it imports no torch).
"""
from __future__ import annotations

from dataclasses import dataclass
import hashlib
import json
import os
from pathlib import Path
from typing import Callable

import numpy as np

NO_MAP_SITE = "no_map"
KEEP = 5  # accepted models kept per site (and a pinned one besides)


def map_digest(raster) -> str:
    """Name a site by its map: a digest of the raster's cells (0-100, as /map carries them)."""
    h = hashlib.sha256()
    h.update(np.round(np.asarray(raster.image, np.float64) * 100).astype(np.uint8).tobytes())
    h.update(np.array(raster.image.shape, np.int64).tobytes())
    h.update(np.round(np.array([raster.x_min, raster.y_max, raster.resolution]) * 1000)
             .astype(np.int64).tobytes())
    return h.hexdigest()[:16]


def write_json(path: Path, value: dict) -> None:
    """Write ``value`` as JSON, whole or not at all."""
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(json.dumps(value, indent=2) + "\n")
    os.replace(partial, path)


@dataclass(frozen=True)
class SiteModel:
    number: int
    path: Path
    summary: dict


class SiteFolder:
    """The folder of one site (see the module)."""

    def __init__(self, root: str | Path, site: str):
        self.root = Path(root).expanduser()
        self.site = site
        self.path = self.root / site
        self.models_dir = self.path / "models"
        self.store_dir = self.path / "store"

    def make(self, source: str = "") -> "SiteFolder":
        """Create the folder (and its ``site.json`` the first time)."""
        self.models_dir.mkdir(parents=True, exist_ok=True)
        self.store_dir.mkdir(parents=True, exist_ok=True)
        if not (self.path / "site.json").is_file():
            write_json(self.path / "site.json", {"site": self.site, "map": source})
        return self

    def info(self) -> dict:
        try:
            return json.loads((self.path / "site.json").read_text())
        except (OSError, ValueError):
            return {"site": self.site}

    def models(self) -> list[SiteModel]:
        """Every accepted model kept, oldest first."""
        out = []
        for path in sorted(self.models_dir.glob("[0-9][0-9][0-9][0-9].pt")):
            try:
                summary = json.loads(path.with_suffix(".json").read_text())
            except (OSError, ValueError):
                summary = {}
            out.append(SiteModel(int(path.stem), path, summary))
        return out

    def pinned(self) -> int | None:
        try:
            return int((self.path / "pinned").read_text().strip())
        except (OSError, ValueError):
            return None

    def pin(self, number: int | None) -> None:
        """Resume model ``number`` at this site from now on (None: the newest again)."""
        if number is None:
            (self.path / "pinned").unlink(missing_ok=True)
            return
        if number not in {m.number for m in self.models()}:
            raise KeyError(f"site {self.site}: no model {number:04d}")
        partial = self.path / ".pinned.partial"
        partial.write_text(f"{number:04d}\n")
        os.replace(partial, self.path / "pinned")

    def resume(self) -> SiteModel | None:
        """Name the model this site starts from: the pinned one, else the newest, else None."""
        models = self.models()
        pinned = self.pinned()
        for model in models:
            if model.number == pinned:
                return model
        return models[-1] if models else None

    def add_model(self, write: Callable[[Path], None], summary: dict) -> SiteModel:
        """Keep a newly accepted model: ``write(path)`` writes it; the oldest beyond KEEP go."""
        self.make()
        models = self.models()
        number = (models[-1].number + 1) if models else 1
        path = self.models_dir / f"{number:04d}.pt"
        write(path)
        write_json(path.with_suffix(".json"), {**summary, "model": number})
        pinned = self.pinned()
        for old in self.models()[:-KEEP]:
            if old.number != pinned:
                old.path.unlink(missing_ok=True)
                old.path.with_suffix(".json").unlink(missing_ok=True)
        return SiteModel(number, path, summary)

    def roll_back(self, path: Path) -> None:
        """Set aside a model that proved worse live: kept as ``NNNN.rolled_back.pt``."""
        path = Path(path)
        for suffix in (".pt", ".json"):
            source = path.with_suffix(suffix)
            if source.is_file():
                os.replace(source, source.with_name(f"{path.stem}.rolled_back{suffix}"))

    def remove_partials(self) -> None:
        """Remove what a kill left half-written (a save is a rename of a whole file)."""
        for folder in (self.models_dir, self.store_dir, self.path):
            for partial in folder.glob(".*.partial"):
                partial.unlink(missing_ok=True)


def sites(root: str | Path) -> list[SiteFolder]:
    """Every site folder under ``root`` (an ``adaptation_dir``)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        return []
    return [SiteFolder(root, path.name) for path in sorted(root.iterdir())
            if (path / "site.json").is_file()]
