"""
What the node and its live adaptation worker say to each other, and where the worker writes.

The node (``live.node_side``) and the worker process (``learning.live``) share only this module:
it imports no torch and no training code, so the node process never loads the training stack.
The node records each accepted observation (:class:`Observation`), sends them as rows of
:data:`ROW_FIELDS` (:func:`observation_rows`) with the site's map, and is told of each status
and each accepted model; the worker is started by its module path (:func:`start_worker`).

Messages to the worker: :class:`Rows`, :class:`Raster`, :class:`Reset`, :class:`RolledBack`,
:class:`Stop`.
Messages from it: :class:`Status`, :class:`Accepted`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import importlib
from pathlib import Path
import tempfile
from typing import NamedTuple

import numpy as np

from ..common.errors import RecogError

#: the columns of an observation row; ``stamp_ms`` the observation's own stamp in milliseconds,
#: ``track`` the node's integer for the object's label, ``agent`` :data:`CAR_CODE` or
#: :data:`OTHER_CODE`
ROW_FIELDS = ("stamp_ms", "track", "agent", "x", "y", "vx", "vy", "psi")
#: the dataset's agent type codes (``data.interaction.tracks.CAR``, ``PEDESTRIAN``)
CAR_CODE, OTHER_CODE = 0, 1
#: why the worker refuses a sample (its target's track failed a physical check) and a candidate
#: (the rule it broke first), in the order they are judged; it counts both in its Status
SAMPLE_REFUSALS = ("gap", "jump", "acceleration", "yaw_rate")
GATE_REFUSALS = ("validation", "reference", "sanity")
#: the function the worker process runs, by module path (the node never imports it)
WORKER = ("recog_ros.learning.live", "worker_main")


class Observation(NamedTuple):
    """One accepted observation, as the node's core filed it."""

    label: str
    agent: str
    stamp_ns: int
    x: float
    y: float
    vx: float
    vy: float
    yaw: float


def observation_rows(observations: list[Observation], ids: dict[str, int]) -> np.ndarray:
    """Turn observations into rows of ``ROW_FIELDS``; ``ids`` numbers the labels (grows)."""
    out = np.empty((len(observations), len(ROW_FIELDS)), np.float64)
    for i, o in enumerate(observations):
        track = ids.setdefault(o.label, len(ids))
        agent = CAR_CODE if o.agent == "car" else OTHER_CODE
        out[i] = (o.stamp_ns / 1e6, track, agent, o.x, o.y, o.vx, o.vy, o.yaw)
    return out


@dataclass(frozen=True)
class Rows:
    """Observation rows (``ROW_FIELDS``) of the last second."""

    rows: np.ndarray


@dataclass(frozen=True)
class Raster:
    """The site's map (a ``data.raster.MapRaster``): GH samples are cut from it."""

    raster: object


@dataclass(frozen=True)
class Reset:
    """The node's time base changed (a bag loop, a new clock): sampling starts again."""


@dataclass(frozen=True)
class Stop:
    """End the worker."""


@dataclass(frozen=True)
class RolledBack:
    """The node undid a swap (the new model proved worse live): go on from ``path``."""

    path: str


@dataclass(frozen=True)
class Status:
    """The worker's counts and state, after each sampling and each round."""

    values: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Accepted:
    """A candidate went live: its checkpoint's path and its summary."""

    path: str
    summary: dict


def writable_folder(folder: Path, what: str) -> Path:
    """Make ``folder`` if need be and write a file in it; RecogError naming ``what`` if not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write_test."):
            pass
    except OSError as error:
        raise RecogError(f"{what}: cannot write there ({error.strerror or error})") from None
    return folder


def run_by_path(module: str, function: str, *args) -> None:
    """Import ``module`` and call its ``function``: a process's target named by module path."""
    getattr(importlib.import_module(module), function)(*args)


def start_worker(setup: dict):
    """
    Start the worker (:data:`WORKER`) in a process of its own: (process, inbox, outbox).

    ``spawn``, not fork: the caller may hold DDS and inference threads a fork would copy
    half-way. The child imports the worker's module; this process does not.
    """
    import multiprocessing
    context = multiprocessing.get_context("spawn")
    inbox, outbox = context.Queue(), context.Queue()
    process = context.Process(target=run_by_path, name="recog_adaptation",
                              args=(*WORKER, inbox, outbox, setup), daemon=True)
    process.start()
    return process, inbox, outbox
