"""The one parameter table: the YAML file, the checks, and the settings the core reads."""
from __future__ import annotations

from pathlib import Path

import pytest
from recog_ros.predictor import parameters

CONFIG = Path(__file__).resolve().parents[2] / "config" / "predictor.param.yaml"


def test_param_file_is_the_table():
    """config/predictor.param.yaml is what `recog params` writes from the table."""
    assert CONFIG.read_text() == parameters.yaml_text(), (
        "config/predictor.param.yaml differs from the parameter table: "
        "run `recog params --out config/predictor.param.yaml`")


def test_param_file_parses_to_the_defaults():
    import yaml
    values = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]
    assert values == {p.name: p.default for p in parameters.PARAMETERS}


@pytest.mark.parametrize("name, value, message", [
    ("rate_hz", 500.0, r"\[0.5, 50.0\]"),
    ("rate_hz", "fast", "must be a float"),
    ("rate_hz", float("nan"), "finite"),
    ("fallback", "teleport", "constant_velocity"),
    ("min_history_steps", 2.5, "must be a int"),
    ("min_history_steps", True, "must be a int"),
    ("target_agent_types", [], "at least one"),
    ("target_agent_types", ["car", ""], "no empty names"),
    ("nonsense", 1, "unknown parameter"),
])
def test_bad_values_are_refused_with_the_reason(name, value, message):
    with pytest.raises(ValueError, match=message):
        parameters.check(name, value)


def test_integers_are_floats_and_settings_check_on_assignment():
    assert parameters.check("rate_hz", 10) == 10.0 and isinstance(parameters.check("rate_hz", 10),
                                                                  float)
    settings = parameters.Settings(neighbour_radius_m=15)
    assert settings.neighbour_radius_m == 15.0 and settings.min_history_steps == 10
    with pytest.raises(ValueError):
        settings.max_targets = -1
    assert settings.max_targets == 0
    default = parameters.BY_NAME["target_agent_types"].default
    assert parameters.Settings().target_agent_types is not default  # no shared mutable default
