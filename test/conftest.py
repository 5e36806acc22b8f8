"""Shared fixtures: small hand-specified INTERACTION-format scenes, written by code."""
from __future__ import annotations

import os
from pathlib import Path
import sys

from hypothesis import settings
import numpy as np
import pytest

# the test helpers (scenes.py, reference_arrays.py) importable, after the repository root: the
# test folders mirror the layers, and test/msg_adapters must not shadow the package of that name
sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).parent)]
# `make test` runs two pytest-xdist workers on the two cores: one torch thread each
WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
os.environ.setdefault("OMP_NUM_THREADS", "1" if WORKERS > 1 else "2")

from scenes import write_toy_root  # noqa: E402

HOME_ROS = Path("~/.ros").expanduser()
TEST_DIR = Path(__file__).parent
# the tests that put nodes or players on DDS: under `--dist loadgroup` they run one after another
# on one worker, so that no two of them share a ROS domain (each picks one at random or by pid)
DDS_TESTS = ("ros/", "data/test_bag.py")


def pytest_collection_modifyitems(config, items):
    """Put every DDS test in the xdist group ``dds`` (one worker, one at a time)."""
    for item in items:
        where = Path(str(item.fspath)).resolve().relative_to(TEST_DIR.resolve()).as_posix()
        if where.startswith(DDS_TESTS):
            item.add_marker(pytest.mark.xdist_group("dds"))


def _files_under(folder: Path) -> set[str]:
    return {str(Path(d) / n) for d, _, names in os.walk(folder) for n in names}


@pytest.fixture(scope="session", autouse=True)
def ros_home_of_the_suite(tmp_path_factory):
    """
    Keep the suite out of the user's ``~/.ros``.

    ROS_HOME (rcl's logs, the node's default adaptation_dir) is a temporary folder for this
    process and every node it starts; after the suite, nothing new may be under ``~/.ros``.
    """
    before = _files_under(HOME_ROS)
    previous = os.environ.get("ROS_HOME")
    os.environ["ROS_HOME"] = str(tmp_path_factory.mktemp("ros_home"))
    yield Path(os.environ["ROS_HOME"])
    if previous is None:
        os.environ.pop("ROS_HOME")
    else:
        os.environ["ROS_HOME"] = previous
    new = sorted(_files_under(HOME_ROS) - before)
    assert not new, f"the suite wrote into {HOME_ROS}: {new[:5]}"


# the property tests draw the same examples on every run, so that the suite that gates a change
# is reproducible; `HYPOTHESIS_PROFILE=explore pytest test/msg_adapters` draws new ones to look
# for failures, and whatever it finds is added to the test as an @example
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture
def toy_root(tmp_path) -> Path:
    """Write a v1.x root with one straight-road scenario 'toy_road' and one track file."""
    return write_toy_root(tmp_path / "root", layout="v1.x")


@pytest.fixture
def toy_root_v12(tmp_path) -> Path:
    return write_toy_root(tmp_path / "root12", layout="v1.2")


@pytest.fixture
def rng():
    return np.random.default_rng(0)
