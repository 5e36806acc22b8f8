"""Docstring conventions with the ROS 2 settings (ament_pep257), as ros2 packages ship it."""
from pathlib import Path

from ament_pep257.main import main
import pytest

ROOT = Path(__file__).resolve().parents[1]
# the project's shared realism check, kept byte for byte as it is shared
VENDORED = ROOT / "recog_ros" / "data" / "synth" / "realism" / "stats.py"


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(ROOT / name) for name in ("recog_ros", "msg_adapters", "test")]
              + ["--exclude", str(VENDORED)])
    assert rc == 0, "Found code style errors / warnings"
