"""
Map crops as lists of their lit pixels, sampled straight from the raster's lit pixels (Numba).

A map raster is mostly background: lane lines and borders light a few per cent of its pixels,
and a target's 160 x 160 patch about 2 %. ``MapRaster.crops`` writes every patch pixel (cv2's
nearest-pixel warp), and the map encoder's first convolution, which only needs the lit ones
(``accel.map_kernels``), reads them all back. Here a crop is made the other way round: the
raster's lit pixels are listed once, row by row; for a target, the lit raster pixels under its
patch are visited, and each is mapped back to the patch pixels whose nearest raster pixel it is.
The test is the warp's own rule: patch pixel (j, i) takes raster pixel
(floor(m00 j + m01 i + m02 + 0.5), floor(m10 j + m11 i + m12 + 0.5)), evaluated in double as
OpenCV 5.1's ``warpAffine`` does, so ``LitPatches.dense()`` equals ``MapRaster.crops`` pixel for
pixel (``test/data/test_lit_crops.py``). Each patch's list comes out in row-major pixel order, the
order in which the dense kernel meets the pixels, so both give bit-identical features.

Crops more than ``MAX_LIT_FRACTION`` lit in all are not worth listing (the dense convolution is
faster there): ``lit_crops`` then returns None and the caller takes dense crops.
"""
from __future__ import annotations

import numba
import numpy as np

from ..common.lit_patches import DE_BRUIJN_64, LitPatches, LOWEST_BIT, MAX_LIT_FRACTION


def list_lit_pixels(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """List the non-zero pixels by row: (row_start (H + 1,), column, value), columns sorted."""
    rows, columns = np.nonzero(image)
    row_start = np.searchsorted(rows, np.arange(image.shape[0] + 1)).astype(np.int64)
    return row_start, columns.astype(np.int64), image[rows, columns].astype(np.float32)


def lit_crops(lit: tuple[np.ndarray, np.ndarray, np.ndarray], shape: tuple[int, int],
              matrices: np.ndarray, size: int,
              max_lit: float = MAX_LIT_FRACTION) -> LitPatches | None:
    """
    Crop the patches of ``matrices`` (N, 2, 3: patch pixel -> raster pixel) as lit-pixel lists.

    ``lit`` from :func:`list_lit_pixels` of a raster of ``shape``; None when more than
    ``max_lit`` of all the patches' pixels are lit.
    """
    count = len(matrices)
    capacity = int(max_lit * size * size * count)
    index = np.empty(capacity, np.int64)
    value = np.empty(capacity, np.float32)
    offsets = np.zeros(count + 1, np.int64)
    if count and not _lit_crops(*lit, int(shape[0]), int(shape[1]),
                                np.ascontiguousarray(matrices, np.float64), int(size), index,
                                value, offsets):
        return None
    return LitPatches(index[:offsets[-1]], value[:offsets[-1]], offsets, int(size))


@numba.njit(error_model="numpy", nogil=True)
def _lit_crops(row_start, columns, values, height, width, matrices, size, index, value,
               offsets):
    """Fill index / value / offsets patch by patch; False once they would overflow."""
    words = (size * size + 63) // 64
    mask = np.zeros(words, np.uint64)        # this patch's lit pixels
    found = np.empty(size * size, np.float32)  # their values, by pixel
    total = 0
    for k in range(matrices.shape[0]):
        a, b, c = matrices[k, 0, 0], matrices[k, 0, 1], matrices[k, 0, 2]
        d, e, f = matrices[k, 1, 0], matrices[k, 1, 1], matrices[k, 1, 2]
        # raster -> patch; a raster pixel's cell maps to a parallelogram of these half-extents
        det = a * e - b * d
        ia, ib, ic, id_ = e / det, -b / det, -d / det, a / det
        reach_j = 0.5 * (abs(ia) + abs(ib)) + 1e-3
        reach_i = 0.5 * (abs(ic) + abs(id_)) + 1e-3
        # the raster rows and columns under the patch
        x_lo, x_hi, y_lo, y_hi = np.inf, -np.inf, np.inf, -np.inf
        for cj in (-0.5, size - 0.5):
            for ci in (-0.5, size - 0.5):
                px = a * cj + b * ci + c
                py = d * cj + e * ci + f
                x_lo, x_hi = min(x_lo, px), max(x_hi, px)
                y_lo, y_hi = min(y_lo, py), max(y_hi, py)
        x0, x1 = max(int(np.floor(x_lo)) - 1, 0), min(int(np.ceil(x_hi)) + 1, width - 1)
        y0, y1 = max(int(np.floor(y_lo)) - 1, 0), min(int(np.ceil(y_hi)) + 1, height - 1)
        n = 0
        for y in range(y0, y1 + 1):
            start, stop = row_start[y], row_start[y + 1]
            if start == stop:
                continue
            p = start + np.searchsorted(columns[start:stop], x0)
            while p < stop and columns[p] <= x1:
                x = columns[p]
                cj = ia * (x - c) + ib * (y - f)
                ci = ic * (x - c) + id_ * (y - f)
                for i in range(max(int(np.ceil(ci - reach_i)), 0),
                               min(int(np.floor(ci + reach_i)), size - 1) + 1):
                    for j in range(max(int(np.ceil(cj - reach_j)), 0),
                                   min(int(np.floor(cj + reach_j)), size - 1) + 1):
                        # the warp's nearest-pixel rule, evaluated as OpenCV does
                        if (int(np.floor(a * j + b * i + c + 0.5)) == x
                                and int(np.floor(d * j + e * i + f + 0.5)) == y):
                            q = i * size + j
                            mask[q >> 6] |= np.uint64(1) << np.uint64(q & 63)
                            found[q] = values[p]
                            n += 1
                p += 1
        if total + n > index.shape[0]:
            return False
        for w in range(words):  # row-major order
            bits = mask[w]
            while bits != 0:
                low = bits & (~bits + np.uint64(1))
                bits ^= low
                q = w * 64 + LOWEST_BIT[(low * DE_BRUIJN_64) >> np.uint64(58)]
                index[total] = q
                value[total] = found[q]
                total += 1
            mask[w] = 0
        offsets[k + 1] = total
    return True
