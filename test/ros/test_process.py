"""Process settings the node applies at start-up."""
from __future__ import annotations


def test_allocator_tuning_applies_on_glibc():
    import platform
    from recog_ros.ros.process import MMAP_THRESHOLD, tune_allocator
    line = tune_allocator()
    if platform.libc_ver()[0] == "glibc":
        assert line.startswith("allocator: glibc mmap threshold")
        assert f"{MMAP_THRESHOLD >> 20} MiB" in line
    else:
        assert "left as is" in line
