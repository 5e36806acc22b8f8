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
    <adaptation_dir>/<site>/raster.npz         the site's map raster: its samples' map crops
                                                are cut from it again when a prior is built
    <adaptation_dir>/priors/NNNN.pt            priors: the configured model fine-tuned on the
    <adaptation_dir>/priors/NNNN.json          samples of other sites, and which sites

A site with no accepted model of its own starts from the prior of the other sites (``priors``;
``learning.prior`` builds them), never from one that holds its own samples. The whole folder is
kept within a disk bound (``disk.enforce_disk_bound``).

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
STORE_PARTS = "[0-9]" * 8 + ".npz"


def adaptation_root(value: str) -> Path:
    """
    Return the folder an ``adaptation_dir`` names: ``$ROS_HOME`` as ROS 2 reads it, then ``~``.

    ROS 2 keeps a user's state under ``ROS_HOME`` (default ``~/.ros``, its log folder too); a
    test run or a container that moves it moves what the node learns with it.
    """
    ros_home = os.environ.get("ROS_HOME") or "~/.ros"
    if value == "$ROS_HOME" or value.startswith("$ROS_HOME/"):
        value = ros_home + value[len("$ROS_HOME"):]
    return Path(value).expanduser()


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
        self.root = adaptation_root(str(root))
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

    @property
    def raster_path(self) -> Path:
        return self.path / "raster.npz"

    def save_raster(self, raster) -> None:
        """Keep the site's map raster (once: a site is its map), written whole or not at all."""
        if raster is None or self.raster_path.is_file():
            return
        partial = self.path / ".raster.npz.partial"
        with partial.open("wb") as handle:
            np.savez_compressed(handle, image=np.asarray(raster.image, np.float32),
                                placement=np.array([raster.x_min, raster.y_max,
                                                    raster.resolution]))
        os.replace(partial, self.raster_path)

    def load_raster(self) -> tuple[np.ndarray, float, float, float] | None:
        """
        Return the kept raster as (image, x_min, y_max, resolution), None where none was.

        Plain arrays: this layer knows no map types (``learning.prior`` makes the raster).
        """
        try:
            with np.load(self.raster_path) as kept:
                x_min, y_max, resolution = (float(v) for v in kept["placement"])
                return kept["image"], x_min, y_max, resolution
        except (OSError, ValueError, KeyError):
            return None

    def store_parts(self) -> list[Path]:
        """Return the sample store's files, oldest first."""
        return sorted(self.store_dir.glob(STORE_PARTS))

    def store_bytes(self) -> int:
        return sum(file_size(path) for path in self.store_parts())

    def info(self) -> dict:
        try:
            return json.loads((self.path / "site.json").read_text())
        except (OSError, ValueError):
            return {"site": self.site}

    def models(self) -> list[SiteModel]:
        """Every accepted model kept, oldest first (one without a readable summary too)."""
        return numbered_models(self.models_dir, without_summary=True)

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
        """Keep a newly accepted model (:func:`add_numbered`); the oldest beyond KEEP go."""
        self.make()
        return add_numbered(self.models_dir, write, summary, "model", KEEP, self.pinned())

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


def numbered_models(folder: Path, without_summary: bool) -> list[SiteModel]:
    """
    Return the ``NNNN.pt`` models in ``folder``, oldest first, each with its ``NNNN.json``.

    ``without_summary``: whether a model whose summary does not read is listed (with ``{}``).
    """
    out = []
    for path in sorted(folder.glob("[0-9][0-9][0-9][0-9].pt")):
        try:
            summary = json.loads(path.with_suffix(".json").read_text())
        except (OSError, ValueError):
            if not without_summary:
                continue
            summary = {}
        out.append(SiteModel(int(path.stem), path, summary))
    return out


def sites(root: str | Path) -> list[SiteFolder]:
    """Every site folder under ``root`` (an ``adaptation_dir``)."""
    root = adaptation_root(str(root))
    if not root.is_dir():
        return []
    return [SiteFolder(root, path.name) for path in sorted(root.iterdir())
            if (path / "site.json").is_file()]


def add_numbered(folder: Path, write: Callable[[Path], None], summary: dict, key: str,
                 keep: int, spare: int | None = None) -> SiteModel:
    """
    Keep a new ``NNNN.pt`` in ``folder``, the next number: ``write(path)`` writes it.

    A site's accepted models and the priors are both kept so: the checkpoint written beside
    its place and renamed into it, then its summary (with ``key``: its number); the oldest
    beyond the newest ``keep`` go, but ``spare`` (a pinned model's number).
    """
    folder.mkdir(parents=True, exist_ok=True)
    kept = numbered_models(folder, without_summary=True)  # every number taken, read or not
    number = (kept[-1].number + 1) if kept else 1
    path = folder / f"{number:04d}.pt"
    partial = folder / f".{path.name}.partial"
    write(partial)
    os.replace(partial, path)
    write_json(path.with_suffix(".json"), {**summary, key: number})
    for old in numbered_models(folder, without_summary=True)[:-keep]:
        if old.number != spare:
            old.path.unlink(missing_ok=True)
            old.path.with_suffix(".json").unlink(missing_ok=True)
    return SiteModel(number, path, summary)


def file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0
