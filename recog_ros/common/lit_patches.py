"""
Map patches given by their lit pixels: what ``data.lit_crops`` makes and ``model`` reads.

A target's map patch is about 2 % lit (lane lines and borders on background). Listing the lit
pixels, patch by patch in row-major order, carries the same patch as the dense array without
writing and reading back its empty pixels. Also here: the table both layers' compiled kernels
use to walk a 64-bit mask's set bits in order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: above this lit fraction the dense convolution is faster than one over lit pixels
#: (``accel.map_kernels``, docs/benchmarks.md), so patches that lit are neither listed nor
#: convolved pixel by pixel
MAX_LIT_FRACTION = 0.05
#: de Bruijn multiplier: (low * DE_BRUIJN_64) >> 58 indexes LOWEST_BIT for low = a single set bit
DE_BRUIJN_64 = np.uint64(0x03F79D71B4CB0A89)
LOWEST_BIT = np.zeros(64, np.int64)
for _bit in range(64):
    LOWEST_BIT[((1 << _bit) * 0x03F79D71B4CB0A89 & (2**64 - 1)) >> 58] = _bit


@dataclass
class LitPatches:
    """
    N square patches by their lit pixels: patch k's are ``index[offsets[k]:offsets[k + 1]]``.

    index: row-major pixel index (row * size + column), increasing within a patch; value: the
    pixel values (float32, non-zero); unlisted pixels are 0.
    """

    index: np.ndarray    # (L,) int64
    value: np.ndarray    # (L,) float32
    offsets: np.ndarray  # (N + 1,) int64, offsets[0] = 0
    size: int

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, part: slice) -> "LitPatches":
        """Patches ``part`` (a slice with step 1), sharing the arrays."""
        start, stop, step = part.indices(len(self))
        if step != 1:
            raise ValueError("LitPatches take contiguous slices only")
        stop = max(start, stop)
        lo, hi = self.offsets[start], self.offsets[stop]
        return LitPatches(self.index[lo:hi], self.value[lo:hi],
                          self.offsets[start:stop + 1] - lo, self.size)

    def dense(self) -> np.ndarray:
        """(N, size, size) float32, the patches as arrays."""
        out = np.zeros((len(self), self.size * self.size), np.float32)
        out[np.repeat(np.arange(len(self)), np.diff(self.offsets)), self.index] = self.value
        return out.reshape(len(self), self.size, self.size)
