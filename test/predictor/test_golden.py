"""
The predictor's paths and modes on a bundled bag are what they were before the structure change.

``golden_replay.py`` feeds the bag's updates through the core in order, without ROS timing, in a
process of its own with the arithmetic pinned to one instruction set; its numbers are compared
with ``golden/roundabout_s100.npz``, which was written by the code before issue 31's refactor.
Integers (stamps, labels, reasons, mode counts) must be equal; positions within one tolerance,
1e-4 m, on every host. A CPU's name does not say which instructions it has (one name covers hosts
with and without AVX-512), and even pinned kernels may round float32 differently on another one
(8e-6 m seen between pinned and unpinned arithmetic), so no tolerance is chosen by the name: a
change of behaviour (another neighbour, a step off, modes in another order) moves positions by
centimetres or more, far beyond it.
"""
from __future__ import annotations

import subprocess
import sys

from golden_replay import cpu_model, GOLDEN, pinned_environment, ROOT
import numpy as np
import pytest

TOLERANCE_M = 1e-4


@pytest.mark.slow
def test_the_bundled_bag_gives_the_golden_paths_and_modes(tmp_path):
    out = tmp_path / "now.npz"
    run = subprocess.run([sys.executable, str(ROOT / "test" / "predictor" / "golden_replay.py"),
                          "--out", str(out)], env=pinned_environment(), capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    golden, now = np.load(GOLDEN), np.load(out)
    assert sorted(now.files) == sorted(golden.files)
    for key in golden.files:
        if key == "generated_on":
            continue
        expected, got = golden[key], now[key]
        assert got.shape == expected.shape, f"{key}: shape {got.shape}, golden {expected.shape}"
        if expected.dtype.kind == "f":
            worst = float(np.abs(got - expected).max()) if expected.size else 0.0
            assert worst <= TOLERANCE_M, (f"{key}: {worst:.3g} m from the golden run (tolerance "
                                          f"{TOLERANCE_M:g} m; written on "
                                          f"{golden['generated_on']}, this host {cpu_model()})")
        else:
            assert (got == expected).all(), f"{key}: differs from the golden run"
