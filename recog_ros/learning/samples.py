"""
Training/evaluation samples: target-centred, heading-rotated windows of a recording.

A sample is one target vehicle at one anchor frame t: its Th past states (t included), the Th past
states of every agent within 20 m at t (padded and masked where shorter), its Tf future
positions, and its pose (x, y, heading) so that the local map crop (PATCH_PX square) is cut on the
fly from the scenario's global raster. The cache is a folder of numpy arrays (``samples.npz``) plus
one raster per scenario (``rasters.npz``) and ``meta.json``.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
from pathlib import Path
import zlib

import numpy as np

from ..common.errors import InputFileError, RecogError
from ..common.frames import (NEIGHBOUR_RADIUS_M, neighbours, PATCH_PX, STATE_DIM, STEP_S,
                             target_heading, to_local)
from ..data.interaction.tracks import CAR, Tracks
from ..data.raster import MapRaster


@dataclass
class SampleSet:
    """Samples in memory (the arrays of one cache folder)."""

    target_hist: np.ndarray    # (N, Th, 5) float32, local frame
    future: np.ndarray         # (N, Tf, 2) float32, local frame
    neighbour_hist: np.ndarray  # (M, Th, 5) float32, local frame of their sample
    neighbour_mask: np.ndarray  # (M, Th) bool, True where the state exists
    neighbour_offsets: np.ndarray  # (N + 1,) int64: neighbours of sample i are [o[i], o[i+1])
    pose: np.ndarray           # (N, 3) float64: map x, y, heading of the target at t
    scenario_index: np.ndarray  # (N,) int32 into scenarios
    track_id: np.ndarray       # (N,) int64
    frame_id: np.ndarray       # (N,) int64: anchor frame t
    scenarios: list[str]
    rasters: list[MapRaster]
    meta: dict

    def __len__(self) -> int:
        return int(self.target_hist.shape[0])

    @property
    def th(self) -> int:
        return int(self.target_hist.shape[1])

    @property
    def tf(self) -> int:
        return int(self.future.shape[1])

    def save(self, folder: str | Path, compressed: bool = False) -> None:
        """Write the cache folder (``compressed``: the arrays zipped, smaller and slower)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        save = np.savez_compressed if compressed else np.savez
        save(folder / "samples.npz", target_hist=self.target_hist, future=self.future,
             neighbour_hist=self.neighbour_hist, neighbour_mask=self.neighbour_mask,
             neighbour_offsets=self.neighbour_offsets, pose=self.pose,
             scenario_index=self.scenario_index, track_id=self.track_id,
             frame_id=self.frame_id)
        np.savez_compressed(folder / "rasters.npz", **{
            f"image_{i}": r.image for i, r in enumerate(self.rasters)},
            placement=np.array([[r.x_min, r.y_max, r.resolution]
                                for r in self.rasters]).reshape(-1, 3))
        (folder / "meta.json").write_text(json.dumps({**self.meta, "scenarios": self.scenarios,
                                                      "samples": len(self)}, indent=2) + "\n")

    @classmethod
    def load(cls, folder: str | Path) -> "SampleSet":
        folder = Path(folder)
        for name in ("samples.npz", "rasters.npz", "meta.json"):
            if not (folder / name).is_file():
                raise InputFileError(folder / name,
                                     "sample cache incomplete: run `recog dataset` first")
        try:
            meta = json.loads((folder / "meta.json").read_text())
            arrays = dict(np.load(folder / "samples.npz"))
            raster_file = np.load(folder / "rasters.npz")
            placement = raster_file["placement"]
            rasters = [MapRaster(raster_file[f"image_{i}"], *placement[i])
                       for i in range(len(placement))]
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as error:
            raise InputFileError(folder, f"sample cache unreadable: {error}") from None
        scenarios = meta.pop("scenarios")
        meta.pop("samples", None)
        return cls(**arrays, scenarios=scenarios, rasters=rasters, meta=meta)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], scenarios: list[str],
                    rasters: list[MapRaster], meta: dict | None = None) -> "SampleSet":
        """
        Make samples from the arrays :func:`build_recording_samples` returns.

        ``scenario_index`` defaults to 0: one scenario.
        """
        counts = arrays["neighbour_count"]
        n = arrays["target_hist"].shape[0]
        return cls(arrays["target_hist"].astype(np.float32), arrays["future"].astype(np.float32),
                   arrays["neighbour_hist"].astype(np.float32),
                   arrays["neighbour_mask"].astype(bool),
                   np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), arrays["pose"],
                   arrays.get("scenario_index", np.zeros(n, np.int32)),
                   arrays["track_id"].astype(np.int64),
                   arrays["frame_id"].astype(np.int64), scenarios, rasters, dict(meta or {}))

    def neighbours_of(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Histories, masks and per-sample counts of the neighbours of the chosen samples."""
        start, stop = self.neighbour_offsets[index], self.neighbour_offsets[index + 1]
        counts = stop - start
        rows = np.repeat(start - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        return self.neighbour_hist[rows], self.neighbour_mask[rows], counts

    def map_crops(self, index: np.ndarray) -> np.ndarray:
        """(len(index), PATCH_PX, PATCH_PX) float32 crops, one batched gather per scenario."""
        out = np.zeros((len(index), PATCH_PX, PATCH_PX), np.float32)
        scenario = self.scenario_index[index]
        for s in np.unique(scenario):
            pick = np.flatnonzero(scenario == s)
            pose = self.pose[index[pick]]
            out[pick] = self.rasters[s].crops(pose[:, 0], pose[:, 1], pose[:, 2])
        return out

    def subset(self, index: np.ndarray) -> "SampleSet":
        hist, mask, counts = self.neighbours_of(index)
        return SampleSet(self.target_hist[index], self.future[index], hist, mask,
                         np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                         self.pose[index],
                         self.scenario_index[index], self.track_id[index], self.frame_id[index],
                         self.scenarios, self.rasters, dict(self.meta))


def dense_states(tracks: Tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(tracks x frames x 5) states, NaN where absent, plus track ids, agent types, first frame."""
    ids, track_index = np.unique(tracks.track_id, return_inverse=True)
    first = int(tracks.frame_id.min())
    frames = int(tracks.frame_id.max()) - first + 1
    grid = np.full((ids.size, frames, STATE_DIM), np.nan, np.float64)
    column = tracks.frame_id - first
    psi = np.where(np.isfinite(tracks.psi), tracks.psi, tracks.headings)
    grid[track_index, column] = np.stack([tracks.x, tracks.y, tracks.vx, tracks.vy, psi], 1)
    agent = np.zeros(ids.size, np.int8)
    agent[track_index] = tracks.agent_type
    return grid, ids, agent, np.int64(first)


def build_recording_samples(tracks: Tracks, th: int, tf: int, stride_frames: int,
                            radius: float = NEIGHBOUR_RADIUS_M) -> dict[str, np.ndarray]:
    """All samples of one recording; the only Python loop is over anchor frames."""
    grid, ids, agent, first = dense_states(tracks)
    present = np.isfinite(grid[..., 0])
    n_frames = grid.shape[1]
    out = {k: [] for k in ("target_hist", "future", "neighbour_hist", "neighbour_mask",
                           "neighbour_count", "pose", "track_id", "frame_id")}
    # complete[i, t]: track i has every frame in [t - th + 1, t + tf]
    window = th + tf
    if n_frames < window:
        return {k: np.zeros((0,)) for k in out}
    cumulative = np.concatenate([np.zeros((len(ids), 1), np.int64), np.cumsum(present, 1)], 1)
    for t in range(th - 1, n_frames - tf):
        if (t + first) % stride_frames:
            continue
        complete = cumulative[:, t + tf + 1] - cumulative[:, t - th + 1] == window
        targets = np.flatnonzero(complete & (agent == CAR))
        if targets.size == 0:
            continue
        now = np.flatnonzero(present[:, t])
        target_pos = grid[targets, t, :2]
        rows, counts = neighbours(grid[now, t, :2], np.searchsorted(now, targets), radius)
        heading = target_heading(grid[targets, t, 2], grid[targets, t, 3], grid[targets, t, 4])
        history = grid[targets, t - th + 1:t + 1]
        out["target_hist"].append(to_local(history, target_pos, heading))
        fut = grid[targets, t + 1:t + tf + 1]
        out["future"].append(to_local(fut, target_pos, heading)[..., :2])
        sample_of = np.repeat(np.arange(targets.size), counts)
        nbr_states = grid[now[rows], t - th + 1:t + 1]
        mask = np.isfinite(nbr_states[..., 0])
        local = to_local(np.nan_to_num(nbr_states), target_pos[sample_of], heading[sample_of])
        local[~mask] = 0.0
        out["neighbour_hist"].append(local)
        out["neighbour_mask"].append(mask)
        out["neighbour_count"].append(counts)
        out["pose"].append(np.concatenate([target_pos, heading[:, None]], 1))
        out["track_id"].append(ids[targets])
        out["frame_id"].append(np.full(targets.size, t + first))
    if not out["target_hist"]:
        return {k: np.zeros((0,)) for k in out}
    return {k: np.concatenate(v) for k, v in out.items()}


def select(arrays: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """Keep the chosen samples of ``build_recording_samples``' arrays, and their neighbours."""
    counts = arrays["neighbour_count"]
    neighbour_mask = np.repeat(mask, counts)
    return {k: (v[neighbour_mask] if k in ("neighbour_hist", "neighbour_mask") else v[mask])
            for k, v in arrays.items()}


def is_validation_recording(name: str, share: float = 0.2) -> bool:
    """Deterministic hold-out of whole recordings (never windows of one file)."""
    return (zlib.crc32(name.encode()) % 1000) < share * 1000


def build_samples(root, scenarios: list[str] | None, th: int, tf: int, stride_s: float,
                  split: str = "all", progress: bool = True) -> SampleSet:
    from tqdm import tqdm

    from ..data.interaction import InteractionRoot, read_lanelet_map

    interaction = InteractionRoot(root)
    names = scenarios or interaction.scenarios()
    unknown = sorted(set(names) - set(interaction.scenarios()))
    if unknown:
        raise RecogError(f"{root}: unknown scenario(s) {unknown}; found {interaction.scenarios()}")
    stride_frames = max(int(round(stride_s / STEP_S)), 1)
    parts, rasters, used = [], [], []
    for scenario in tqdm(names, desc="dataset", unit="scenario", disable=not progress):
        recordings = interaction.load(scenario)
        chosen = []
        for recording, tracks in recordings:
            if split == "all":
                chosen.append((recording, tracks))
            elif interaction.layout == "v1.2":
                if recording.split == split:
                    chosen.append((recording, tracks))
            elif (split == "val") == is_validation_recording(recording.name):
                chosen.append((recording, tracks))
        if not chosen:
            continue
        s_index = len(used)
        used.append(scenario)
        lanelet_map = read_lanelet_map(interaction.map_path(scenario))
        rasters.append(MapRaster.from_lanelet_map(lanelet_map))
        for recording, tracks in chosen:
            part = build_recording_samples(tracks, th, tf, stride_frames)
            if part["target_hist"].shape[0]:
                part["scenario_index"] = np.full(part["target_hist"].shape[0], s_index, np.int32)
                parts.append(part)
    if not parts:
        raise RecogError(f"{root}: no sample with {th} history and {tf} future frames in split "
                         f"'{split}'")
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return SampleSet.from_arrays(merged, used, rasters,
                                 {"root": str(root), "th": th, "tf": tf, "stride_s": stride_s,
                                  "split": split, "layout": interaction.layout})
