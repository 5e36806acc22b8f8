"""
The predictor's parameters: one table that the node, the core and the YAML file all come from.

Each row is a name, a default (whose Python type is the parameter's type), a description, and an
optional range, list of choices and read-only flag. The node declares its ROS parameters from
the table (``ros.node``); :class:`Settings` holds the current values for the core;
:func:`check` is the one validation, used by the node's on-set callback and by the core;
``config/predictor.param.yaml`` is :func:`yaml_text` (``recog params`` writes it, a test keeps
the two equal).
"""
from __future__ import annotations

from dataclasses import dataclass
import math

from ..accel.engines import NODE_ENGINES
from ..common.errors import RecogError
from ..common.evidence import MARGIN, WINDOW


@dataclass(frozen=True)
class Parameter:
    name: str
    default: object
    description: str
    range: tuple | None = None      # (low, high), inclusive
    choices: tuple | None = None
    read_only: bool = False          # fixed at start-up (--params-file or -p)

    @property
    def kind(self) -> type:
        return type(self.default)


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("checkpoint", "", "model checkpoint file, or a packaged model's file name "
              "(recog_gh_gru_gat_d4_th30_tf50.pt: one path); empty = the packaged six-mode GH "
              "model", read_only=True),
    Parameter("no_map_checkpoint", "", "model used while no map is loaded (a GR or R "
              "checkpoint); empty = the packaged GR model of the main model's number of modes; "
              "'none' = the main model on an empty map", read_only=True),
    Parameter("rate_hz", 10.0, "ticks per second (sim time when use_sim_time is true)",
              (0.5, 50.0), read_only=True),
    Parameter("neighbour_radius_m", 0.0, "neighbours within this distance join a target's graph; "
              "0 = the checkpoint's radius (the one its training graphs had)", (0.0, 100.0)),
    Parameter("history_timeout_s", 1.0, "forget objects unseen for this long, by message stamps",
              (0.1, 30.0)),
    Parameter("min_history_steps", 10, "0.1 s steps of history a target needs for the model; "
              "fewer get the fallback", (1, 100)),
    Parameter("fallback", "constant_velocity", "for targets the model does not cover",
              choices=("constant_velocity", "none")),
    Parameter("device", "cpu", "torch device", choices=("cpu", "cuda"), read_only=True),
    Parameter("engine", "auto", "inference engine of the model's encoders and decoder; auto = "
              "torch with the compiled kernels (docs/benchmarks.md); one that cannot run here "
              "falls back to torch", choices=NODE_ENGINES, read_only=True),
    Parameter("max_targets", 0, "model targets per tick, most recently updated first; 0 = all",
              (0, 10000)),
    Parameter("target_agent_types", ["car"], "agent types that are predicted (the part of "
              "child_frame_id before the id)"),
    Parameter("map_file", "", "Lanelet2 OSM to rasterize instead of waiting for /map",
              read_only=True),
    Parameter("map_frame", "map", "the only accepted input frame_id", read_only=True),
    Parameter("inference_threads", 0, "CPU threads running the model, one shard of the targets "
              "each; 0 = one per core, at most 4", (0, 256), read_only=True),
    Parameter("input_timeout_s", 1.0, "no input for this long (steady time): diagnostics WARN",
              (0.1, 600.0)),
    Parameter("future_tolerance_s", 0.5, "stamps further ahead of the node clock are dropped",
              (0.0, 60.0)),
    Parameter("max_abs_position_m", 1.0e7, "positions beyond +- this in map are dropped",
              (1.0, 1.0e9)),
    Parameter("max_speed_mps", 100.0, "speeds above this are dropped", (1.0, 1000.0)),
    Parameter("model_guard", True, "publish constant velocity while the model's realized ADE "
              "is worse than constant velocity's by guard_margin (the model runs on in the "
              "shadow)"),
    Parameter("model_choice", True, "with a map, publish whichever of the map model and the "
              "no-map model did better live, both scored on the same predictions (the other "
              "runs in the shadow on a fifth of the targets); with adaptation on the map model "
              "learns and is judged against the no-map model as it improves"),
    Parameter("model_choice_window", 2000, "paired predictions of the published and the "
              "shadow model in the choice's rolling window; a switch needs a full one",
              (10, 1_000_000)),
    Parameter("guard_margin", 0.1, "how much worse (a fraction of constant velocity's ADE) "
              "engages the guard; it releases once the model is better again", (0.0, 10.0)),
    Parameter("score_window", WINDOW, "scored predictions in the rolling realized ADE of "
              "diagnostics and of the model guard", (10, 100000)),
    Parameter("adaptation", True, "learn the site's traffic (on by default): a worker process "
              "at the lowest priority fine-tunes the model on the node's own realized futures "
              "and swaps in a candidate only when it beats the live model on the newest "
              "samples (docs/interface.md); false at start-up: the configured checkpoint, "
              "nothing read or written in adaptation_dir; false at run time: the worker stops "
              "and what was learnt stays live"),
    Parameter("adaptation_dir", "$ROS_HOME/recog_ros/adaptation", "where the sites' samples, "
              "maps and accepted models and the priors are kept ($ROS_HOME: the environment's, "
              "else ~/.ros); one that cannot be written leaves the node serving frozen",
              read_only=True),
    Parameter("adaptation_disk_mb", 2048, "disk bound of adaptation_dir across all sites: "
              "rolled-back models, then other sites' samples, least recently used first, then "
              "their older models and old priors go first", (64, 1_048_576), read_only=True),
    Parameter("adaptation_memory_mb", 256, "memory cap of the adaptation sample store; the "
              "oldest samples are evicted first", (16, 65536), read_only=True),
    Parameter("adaptation_margin", MARGIN, "how much better (a fraction of the live model's "
              "validation ADE) a candidate must be to go live", (0.0, 0.5), read_only=True),
    Parameter("adaptation_reference_share", 1.0, "how much worse (a fraction) than the "
              "configured checkpoint a candidate may be on the packaged reference set",
              (0.0, 10.0), read_only=True),
    Parameter("adaptation_min_samples", 300, "samples stored before the first round",
              (16, 1_000_000), read_only=True),
    Parameter("adaptation_round_growth", 0.25, "a new round once the store grew by this share "
              "of its size at the last round", (0.0, 100.0), read_only=True),
    Parameter("adaptation_watch_predictions", 300, "after a swap, predictions of the new model "
              "and of the one it replaced scored on the same targets before the swap is kept or "
              "rolled back (by adaptation_margin)", (10, 100000), read_only=True),
    Parameter("adaptation_round_passes", 2.0, "passes over the training samples per round (at "
              "most 1000 batches of 64)", (0.05, 100.0), read_only=True),
    Parameter("modes_max", 6, "the most modes per object on ~/predictions/modes, most likely "
              "first", (1, 64)),
    Parameter("modes_probability_floor", 0.05, "modes less likely than this are not sent on "
              "~/predictions/modes (the most likely always is); the sent keep their calibrated "
              "probabilities, so an object's may sum to less than 1", (0.0, 1.0)),
    Parameter("modes_point_stride", 5, "~/predictions/modes carries every n-th point of a "
              "mode (0.1 s x n apart) and always its first and last; each point's step field "
              "keeps its time", (1, 100)),
    Parameter("max_map_cells", 50_000_000, "maps with more cells are refused (a float32 raster of "
              "this many cells is 200 MB)", (1, 1_000_000_000)),
)
BY_NAME = {p.name: p for p in PARAMETERS}


def check(name: str, value):
    """
    Return the value as the parameter's type, or raise ValueError saying what is wrong.

    Integers are accepted for float parameters (``-p rate_hz:=10``).
    """
    spec = BY_NAME.get(name)
    if spec is None:
        raise ValueError(f"unknown parameter {name!r}")
    kind = spec.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is list:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ValueError(f"{name} must be a list of strings, got {value!r}")
        if not value or any(not v for v in value):
            raise ValueError(f"{name} needs at least one name and no empty names, got "
                             f"{list(value)!r}")
        return list(value)
    if not isinstance(value, kind) or isinstance(value, bool) != (kind is bool):
        raise ValueError(f"{name} must be a {kind.__name__}, got {value!r}")
    if kind is float and not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if spec.range is not None and not spec.range[0] <= value <= spec.range[1]:
        raise ValueError(f"{name} must lie in [{spec.range[0]}, {spec.range[1]}], got {value!r}")
    if spec.choices is not None and value not in spec.choices:
        raise ValueError(f"{name} must be one of {list(spec.choices)}, got {value!r}")
    return value


class ParameterError(RecogError, ValueError):
    """A parameter value that does not fit the checkpoint (a ValueError for the on-set check)."""


def check_against_model(name: str, value, config) -> None:
    """
    Raise ParameterError where a parameter's value does not fit the checkpoint's ``config``.

    The rules between a parameter and the checkpoint live here, once: the node's on-set
    callback, the core's start-up and its run-time updates all call this.
    """
    if name == "min_history_steps" and value > config.th:
        raise ParameterError(f"min_history_steps {value} is more than the checkpoint's Th = "
                             f"{config.th}: every target would get the fallback")


def check_settings_against_model(settings: "Settings", config) -> None:
    """:func:`check_against_model` for every parameter of ``settings``."""
    for spec in PARAMETERS:
        check_against_model(spec.name, getattr(settings, spec.name), config)


class Settings:
    """Current values of every parameter, defaults from the table; assignment is checked."""

    def __init__(self, **values):
        for spec in PARAMETERS:
            default = list(spec.default) if spec.kind is list else spec.default
            object.__setattr__(self, spec.name, default)
        for name, value in values.items():
            setattr(self, name, value)

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, check(name, value))

    def as_dict(self) -> dict:
        return {spec.name: getattr(self, spec.name) for spec in PARAMETERS}


def _yaml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"' if value == "" else value
    if isinstance(value, list):
        return "[" + ", ".join(f'"{v}"' for v in value) + "]"
    return repr(value)


def _yaml_comment(spec: Parameter) -> str:
    text = spec.description
    if spec.choices:
        text += ": " + " | ".join(spec.choices)
    if spec.range:
        text += f" [{spec.range[0]}, {spec.range[1]}]"
    if spec.read_only:
        text += " (read-only)"
    return text


def yaml_text() -> str:
    """``config/predictor.param.yaml``: every parameter with its default, in ROS 2's layout."""
    lines = ["# Parameters of the recog_ros predictor node, every one with its default.",
             "# Written by `recog params --out config/predictor.param.yaml` from",
             "# recog_ros/predictor/parameters.py; test/predictor/test_parameters.py keeps the",
             "# two equal.",
             "# Use: predictor --ros-args --params-file config/predictor.param.yaml",
             "/**:", "  ros__parameters:"]
    width = max(len(f"{spec.name}: {_yaml_value(spec.default)}") for spec in PARAMETERS)
    for spec in PARAMETERS:
        entry = f"{spec.name}: {_yaml_value(spec.default)}"
        lines.append(f"    {entry.ljust(width)}  # {_yaml_comment(spec)}")
    return "\n".join(lines) + "\n"
