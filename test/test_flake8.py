"""flake8 with the ROS 2 settings (ament_flake8's configuration), as ros2 packages ship it."""
from pathlib import Path

from ament_flake8 import main as ament
from ament_flake8.main import main_with_errors
import pytest

ROOT = Path(__file__).resolve().parents[1]
# the project's shared realism check, kept byte for byte as it is shared
VENDORED = ROOT / "recog_ros" / "data" / "synth" / "realism" / "stats.py"


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(tmp_path):
    # ament's settings, checked in this process (``jobs = 1``): flake8's default pool forks it,
    # and a fork of a process that other tests left threads in can hang on a lock they held
    ament_ini = Path(ament.__file__).parent / "configuration" / "ament_flake8.ini"
    config = tmp_path / "flake8.ini"
    config.write_text(ament_ini.read_text().rstrip() + "\njobs = 1\n")
    paths = [str(ROOT / name) for name in ("recog_ros", "msg_adapters", "test", "setup.py")]
    rc, errors = main_with_errors(argv=["--config", str(config), *paths,
                                        "--exclude", str(VENDORED)])
    assert rc == 0, f"Found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)
