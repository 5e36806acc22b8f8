"""
The two INTERACTION root layouts (v1.x and v1.2) and the recordings they hold.

A *recording* is one scene: a whole ``vehicle_tracks_NNN.csv`` (v1.x) or one case of a
v1.2 ``<scenario>_<split>.csv``. Its name (``<scenario>/vehicle_tracks_000`` or
``<scenario>/train/case_12``) is how samples, splits and bags refer back to it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .tracks import read_track_csv, Tracks
from ...common.errors import InputFileError


@dataclass(frozen=True)
class Recording:
    scenario: str
    name: str          # unique within the root, e.g. "DR_X/vehicle_tracks_000"
    path: Path
    split: str         # "train", "val" or "all" (v1.x has no official split)
    case_id: int = -1  # v1.2 case, -1 for a v1.x file


class InteractionRoot:
    """An INTERACTION dataset root in layout v1.x or v1.2 (detected from its folders)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / "maps").is_dir():
            raise InputFileError(self.root, "not an INTERACTION root: no maps/ folder")
        self.layout = "v1.x" if (self.root / "recorded_trackfiles").is_dir() else "v1.2"
        if self.layout == "v1.2" and not any((self.root / s).is_dir() for s in ("train", "val")):
            raise InputFileError(self.root,
                                 "not an INTERACTION root: neither recorded_trackfiles/ "
                                 "(v1.x) nor train/ or val/ (v1.2)")

    def map_path(self, scenario: str) -> Path:
        path = self.root / "maps" / f"{scenario}.osm"
        if not path.is_file():
            raise InputFileError(path, f"map of scenario '{scenario}' not found")
        return path

    def scenarios(self) -> list[str]:
        if self.layout == "v1.x":
            names = {p.name for p in (self.root / "recorded_trackfiles").iterdir() if p.is_dir()}
        else:
            names = set()
            for split in ("train", "val"):
                folder = self.root / split
                if folder.is_dir():
                    names |= {p.stem.rsplit("_", 1)[0] for p in folder.glob(f"*_{split}.csv")}
        return sorted(names)

    def track_files(self, scenario: str) -> list[tuple[Path, str]]:
        """(path, split) of each track CSV of a scenario, sorted."""
        if self.layout == "v1.x":
            folder = self.root / "recorded_trackfiles" / scenario
            if not folder.is_dir():
                raise InputFileError(folder, f"scenario '{scenario}' has no track folder")
            return [(p, "all") for p in sorted(folder.glob("vehicle_tracks_*.csv"))]
        files = []
        for split in ("train", "val"):
            path = self.root / split / f"{scenario}_{split}.csv"
            if path.is_file():
                files.append((path, split))
        if not files:
            raise InputFileError(self.root, f"scenario '{scenario}' has no train/ or val/ CSV")
        return files

    def track_file(self, scenario: str, file_number: int) -> Path:
        name = f"vehicle_tracks_{file_number:03d}.csv"
        path = self.root / "recorded_trackfiles" / scenario / name
        if not path.is_file():
            raise InputFileError(path, "track file not found")
        return path

    def load(self, scenario: str) -> list[tuple[Recording, Tracks]]:
        """Every recording of a scenario with its tracks (v1.2 files split into cases)."""
        out = []
        for path, split in self.track_files(scenario):
            tracks = read_track_csv(path)
            if self.layout == "v1.x":
                out.append((Recording(scenario, f"{scenario}/{path.stem}", path, split), tracks))
            else:
                for case, case_tracks in tracks.cases().items():
                    out.append((Recording(scenario, f"{scenario}/{split}/case_{case}", path, split,
                                          case), case_tracks))
        return out
