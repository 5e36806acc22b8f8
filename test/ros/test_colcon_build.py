"""
The package as ROS 2 tooling sees it: ``colcon build`` in a workspace, the node from the install.

The tracked files are copied into ``<workspace>/src/recog_ros``, built with colcon (the
ament_python build type of package.xml), and ``lib/recog_ros/predictor`` is started from the
install space with ``install/setup.bash`` sourced, as ``ros2 run recog_ros predictor`` would.
"""
from __future__ import annotations

import os
from pathlib import Path
import random
import shutil
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
COLCON = Path(sys.executable).parent / "colcon"


def tracked_files() -> list[str]:
    command = ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"]
    listed = subprocess.run(command, cwd=ROOT, capture_output=True, check=True).stdout
    return [name for name in listed.decode().split("\0") if name and (ROOT / name).is_file()]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f"colcon not installed beside {sys.executable} (requirements.txt)")
    ws = tmp_path_factory.mktemp("colcon_ws")
    for name in tracked_files():
        target = ws / "src" / "recog_ros" / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    env = dict(os.environ, PATH=f"{COLCON.parent}{os.pathsep}{os.environ['PATH']}")
    build = subprocess.run([str(COLCON), "build", "--event-handlers", "console_direct-"], cwd=ws,
                           env=env, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return ws


def in_install_space(ws: Path, command: str, **kwargs) -> subprocess.Popen:
    """Run a shell command with the workspace's install/setup.bash sourced."""
    return subprocess.Popen(["bash", "-c", f". install/setup.bash && {command}"], cwd=ws,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def test_colcon_installs_the_package_layout(workspace):
    prefix = workspace / "install" / "recog_ros"
    assert (prefix / "lib" / "recog_ros" / "predictor").is_file()
    assert (prefix / "share" / "recog_ros" / "package.xml").is_file()
    assert (prefix / "share" / "recog_ros" / "config" / "predictor.param.yaml").is_file()
    index = prefix / "share" / "ament_index" / "resource_index" / "packages"
    assert (index / "recog_ros").is_file()
    site = next((prefix / "lib").glob("python3*/site-packages"))
    packaged = site / "recog_ros" / "model" / "packaged"
    assert (packaged / "recog_gh_gru_gat_d4_th30_tf50.pt").is_file()
    where = in_install_space(workspace, f"{sys.executable} -c 'import recog_ros; "
                             "print(recog_ros.__file__)'")
    out, _ = where.communicate(timeout=60)
    assert out.strip().startswith(str(site)), out  # the install space, not the source checkout


def test_installed_predictor_comes_up_and_shuts_down_cleanly(workspace):
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 200)), PYTHONUNBUFFERED="1")
    node = in_install_space(workspace, "exec install/recog_ros/lib/recog_ros/predictor --ros-args "
                            "--params-file install/recog_ros/share/recog_ros/config/"
                            "predictor.param.yaml", env=env)
    lines, deadline = [], time.monotonic() + 120
    try:
        os.set_blocking(node.stdout.fileno(), False)
        while time.monotonic() < deadline and node.poll() is None:
            chunk = node.stdout.readline()
            if chunk:
                lines.append(chunk)
                if "allocator:" in chunk:  # main() logs it once the node is constructed
                    break
            else:
                time.sleep(0.05)
        time.sleep(1.5)  # a few ticks and one diagnostics message on its own threads
        log = "".join(lines)
        assert node.poll() is None, f"predictor exited early:\n{log}"
        assert "model GH/gru/gat/d4 Th=30 Tf=50" in log and "allocator:" in log, log
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
    assert node.returncode == 0, "".join(lines)
