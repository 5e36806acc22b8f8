"""
INTERACTION track CSVs into a columnar, validated structure.

Both dataset layouts share the columns ``track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,
psi_rad,length,width``; v1.2 files lead with ``case_id``.
Rows are checked as they are parsed, so an error names the file, the line and the column.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
import math
from pathlib import Path

import numpy as np

from ...common.errors import TrackFileError

TRACK_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy",
                 "psi_rad", "length", "width")
AGENT_TYPES = ("car", "pedestrian/bicycle")
CAR, PEDESTRIAN = 0, 1
FRAME_DT_MS = 100
_FLOAT_COLUMNS = ("x", "y", "vx", "vy", "psi_rad", "length", "width")
_OPTIONAL_FOR_PEDESTRIANS = ("psi_rad", "length", "width")


def track_label(track_id: int) -> str:
    """Spell a track id as the dataset does: pedestrians in v1.x/v1.2 files are ``P<n>``."""
    return f"P{-track_id}" if track_id < 0 else str(track_id)


def parse_track_label(text: str) -> int:
    """Inverse of :func:`track_label`; raises ValueError for anything else."""
    text = text.strip()
    if text[:1] in ("P", "p"):
        number = int(text[1:])
        if number <= 0:
            raise ValueError(text)
        return -number
    value = int(text)
    if value < 0:
        raise ValueError(text)
    return value


@dataclass
class Tracks:
    """
    States of every agent of one recording, one row per (case, track, frame).

    Rows are sorted by (case_id, track_id, frame_id). ``case_id`` is -1 for v1.x files.
    Pedestrian rows may hold NaN in psi, length and width, as the dataset leaves them empty.
    """

    source: str
    case_id: np.ndarray
    track_id: np.ndarray
    frame_id: np.ndarray
    timestamp_ms: np.ndarray
    agent_type: np.ndarray  # int8 index into AGENT_TYPES
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    psi: np.ndarray
    length: np.ndarray
    width: np.ndarray
    line: np.ndarray = field(default=None)  # source line of each row (1-based), for messages

    ARRAYS = ("case_id", "track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx",
              "vy", "psi", "length", "width", "line")

    def __len__(self) -> int:
        return int(self.track_id.shape[0])

    def select(self, mask_or_index) -> "Tracks":
        """Return a new Tracks holding the chosen rows (boolean mask or index array)."""
        return Tracks(source=self.source,
                      **{name: getattr(self, name)[mask_or_index] for name in self.ARRAYS})

    def cases(self) -> dict[int, "Tracks"]:
        """Split a v1.2 file into its cases; each case is its own scene."""
        ids, starts = np.unique(self.case_id, return_index=True)
        bounds = list(starts) + [len(self)]
        return {int(c): self.select(slice(bounds[i], bounds[i + 1])) for i, c in enumerate(ids)}

    def label(self, row: int) -> str:
        """``<agent_type>/<track_id>``, the child_frame_id of the node's inputs."""
        return f"{AGENT_TYPES[self.agent_type[row]]}/{track_label(int(self.track_id[row]))}"

    @property
    def headings(self) -> np.ndarray:
        """Heading per row: psi where given, else the velocity heading (pedestrians), else 0."""
        velocity_heading = np.arctan2(self.vy, self.vx)
        return np.where(np.isfinite(self.psi), self.psi,
                        np.where(np.hypot(self.vx, self.vy) > 0, velocity_heading, 0.0))


def _empty_columns() -> dict[str, list]:
    return {name: [] for name in ("case_id", "track_id", "frame_id", "timestamp_ms", "agent_type",
                                  *_FLOAT_COLUMNS, "line")}


def read_track_csv(path: str | Path) -> Tracks:
    """
    Read one INTERACTION track CSV (v1.x ``vehicle_tracks_NNN.csv`` or v1.2 ``*_train.csv``).

    Raises TrackFileError naming file, line and column for a wrong header, an unparsable or
    non-finite value, an unknown agent type, a duplicate (track_id, frame_id) row or a frame gap.
    """
    path = Path(path)
    if not path.is_file():
        raise TrackFileError(path, "track file not found")
    columns = _empty_columns()
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = [name.strip() for name in next(reader)]
        except StopIteration:
            raise TrackFileError(path, "empty file, expected a header row", line=1) from None
        has_case = header[:1] == ["case_id"]
        expected = (["case_id"] if has_case else []) + list(TRACK_COLUMNS)
        if header != expected:
            bad = next((i for i, (a, b) in enumerate(zip(header, expected)) if a != b),
                       min(len(header), len(expected)))
            got = header[bad] if bad < len(header) else "<missing>"
            want = expected[bad] if bad < len(expected) else "<none>"
            raise TrackFileError(path, f"wrong header: column {bad + 1} is '{got}', expected "
                                 f"'{want}' (header must be {','.join(expected)})", line=1)
        offset = 1 if has_case else 0
        for line_number, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(expected):
                raise TrackFileError(path, f"expected {len(expected)} fields, found {len(row)}",
                                     line=line_number)
            _parse_row(path, line_number, row, offset, columns)
    return _finish(path, columns)


def _parse_row(path: Path, line_number: int, row: list[str], offset: int, columns: dict) -> None:
    def number(index: int, name: str, kind=float):
        text = row[index].strip()
        try:
            value = kind(float(text)) if kind is int else float(text)
        except ValueError:
            raise TrackFileError(path, "not a number", line=line_number, column=name,
                                 value=text) from None
        if kind is int and float(text) != value:
            raise TrackFileError(path, "not an integer", line=line_number, column=name, value=text)
        if not math.isfinite(value):
            raise TrackFileError(path, "not a finite number", line=line_number, column=name,
                                 value=text)
        return value

    columns["case_id"].append(number(0, "case_id", int) if offset else -1)
    try:
        columns["track_id"].append(parse_track_label(row[offset]))
    except ValueError:
        raise TrackFileError(path, "track_id must be a non-negative integer or P<n>",
                             line=line_number, column="track_id", value=row[offset]) from None
    columns["frame_id"].append(number(offset + 1, "frame_id", int))
    columns["timestamp_ms"].append(number(offset + 2, "timestamp_ms", int))
    agent = row[offset + 3].strip()
    if agent not in AGENT_TYPES:
        raise TrackFileError(path, f"unknown agent_type, expected one of {AGENT_TYPES}",
                             line=line_number, column="agent_type", value=agent)
    agent_index = AGENT_TYPES.index(agent)
    columns["agent_type"].append(agent_index)
    for k, name in enumerate(_FLOAT_COLUMNS):
        index = offset + 4 + k
        optional = agent_index == PEDESTRIAN and name in _OPTIONAL_FOR_PEDESTRIANS
        if optional and not row[index].strip():
            columns[name].append(math.nan)
        else:
            columns[name].append(number(index, name))
    columns["line"].append(line_number)


def _finish(path: Path, columns: dict) -> Tracks:
    ints = {name: np.asarray(columns[name], dtype=np.int64)
            for name in ("case_id", "track_id", "frame_id", "timestamp_ms", "line")}
    floats = {name: np.asarray(columns[name], dtype=np.float64) for name in _FLOAT_COLUMNS}
    order = np.lexsort((ints["frame_id"], ints["track_id"], ints["case_id"]))
    tracks = Tracks(source=str(path), agent_type=np.asarray(columns["agent_type"], np.int8)[order],
                    psi=floats.pop("psi_rad")[order],
                    **{k: v[order] for k, v in ints.items()},
                    **{k: v[order] for k, v in floats.items()})
    validate_continuity(tracks)
    return tracks


def validate_continuity(tracks: Tracks) -> None:
    """Each track must be one unbroken run of frames without duplicates (sorted input)."""
    if len(tracks) < 2:
        return
    same_track = (tracks.case_id[1:] == tracks.case_id[:-1]) & (
        tracks.track_id[1:] == tracks.track_id[:-1])
    step = tracks.frame_id[1:] - tracks.frame_id[:-1]
    for bad, reason in ((step == 0,
                         "duplicate row for track {track} frame {frame} (first seen on line "
                         "{previous_line})"),
                        (step > 1,
                         "frame gap in track {track}: frame {previous_frame} is followed by "
                         "{frame}")):
        hits = np.flatnonzero(same_track & bad)
        if hits.size:
            i = hits[0] + 1
            raise TrackFileError(tracks.source, reason.format(
                track=track_label(tracks.track_id[i]), frame=tracks.frame_id[i],
                previous_frame=tracks.frame_id[i - 1], previous_line=tracks.line[i - 1]),
                line=int(tracks.line[i]), column="frame_id", value=int(tracks.frame_id[i]))


def write_track_csv(tracks: Tracks, path: str | Path, with_case_id: bool = False) -> None:
    """Write tracks in the dataset's own format (used by ``recog synth`` and the tests)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def fmt(value: float) -> str:
        return "" if not math.isfinite(value) else f"{value:.3f}"

    with path.open("w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow((["case_id"] if with_case_id else []) + list(TRACK_COLUMNS))
        for i in range(len(tracks)):
            row = [track_label(int(tracks.track_id[i])), int(tracks.frame_id[i]),
                   int(tracks.timestamp_ms[i]), AGENT_TYPES[tracks.agent_type[i]],
                   fmt(tracks.x[i]), fmt(tracks.y[i]), fmt(tracks.vx[i]), fmt(tracks.vy[i]),
                   fmt(tracks.psi[i]), fmt(tracks.length[i]), fmt(tracks.width[i])]
            writer.writerow(([int(tracks.case_id[i])] if with_case_id else []) + row)


def tracks_from_arrays(source: str, **arrays) -> Tracks:
    """Build sorted, validated Tracks from column arrays (missing case_id / line filled in)."""
    n = len(arrays["track_id"])
    arrays.setdefault("case_id", np.full(n, -1, np.int64))
    arrays.setdefault("line", np.arange(n, dtype=np.int64))
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    order = np.lexsort((arrays["frame_id"], arrays["track_id"], arrays["case_id"]))
    tracks = Tracks(source=source, **{k: v[order] for k, v in arrays.items()})
    tracks.agent_type = tracks.agent_type.astype(np.int8)
    validate_continuity(tracks)
    return tracks
