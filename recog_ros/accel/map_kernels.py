"""
Compiled kernel for CPU inference (Numba): the map encoder's first convolution, over lit pixels.

The map patches are rasterised lane borders: about 2 % of their pixels are non-zero. The first
convolution (one input channel, a 16 x 16 kernel at stride 4) is most of the map encoder's
arithmetic when run densely, yet each lit pixel only feeds (16 / 4)^2 outputs of each channel.
Here each patch is scanned in 64-pixel chunks (one vectorised OR skips an empty chunk), and
each lit pixel adds its value times the kernel taps it meets to those outputs. It sums the
same pixel-tap products as the dense convolution, in another order, so it equals ``F.conv2d`` up
to float32 rounding (``test/accel/test_map_kernels.py``); an unlit pixel contributes nothing to
either.

The cost grows with the lit pixels, the dense convolution's does not (docs/benchmarks.md). So the
kernel counts the lit pixels as it goes and gives up once the patches done so far are more than
``MAX_LIT_FRACTION`` lit; ``first_conv_leaky`` then
returns None and the caller runs the dense convolution (a map with filled areas, not lines).

Layout (S: the kernel's size, 16; K names the modes only): for a pixel at column x = stride q +
r, the outputs it feeds in one output row are the S / stride consecutive columns
q - S / stride + 1 .. q, with kernel columns r + stride (S / stride - 1 - i); ``arrange_weight``
lays those taps out contiguously per (kernel row, r), so one pixel's work in one output row is a
single contiguous multiply-add over (S / stride) x C floats into an accumulator padded by
S / stride - 1 on each side (no bounds tests).
"""
from __future__ import annotations

import numba
import numpy as np

from .blas import as_kernel_array, FASTMATH
from ..common.lit_patches import DE_BRUIJN_64, LitPatches, LOWEST_BIT, MAX_LIT_FRACTION

CHUNK = 64  # pixels per skip test and per bit mask


def arrange_weight(weight: np.ndarray, stride: int) -> np.ndarray:
    """(C, 1, S, S) convolution weight -> (S, stride, S / stride * C), the taps per pixel phase."""
    channels, _, k, _ = weight.shape
    per = k // stride
    taps = np.transpose(weight[:, 0], (1, 2, 0))  # (ky, kx, c)
    columns = [r + stride * (per - 1 - i) for r in range(stride) for i in range(per)]
    return as_kernel_array(taps[:, columns].reshape(k, stride, per * channels))


def supports(weight_shape: tuple, stride: tuple) -> bool:
    """Whether the kernel applies: one input channel, a square stride that divides S."""
    _, in_channels, kh, kw = weight_shape
    sy, sx = stride
    return in_channels == 1 and kh == kw and sy == sx and kh % sy == 0


@numba.njit(error_model="numpy", nogil=True, inline="always")
def _phases(length, stride, scale):
    """Per coordinate: (coordinate // stride) * scale and coordinate % stride."""
    quotient = np.empty(length, np.int64)
    phase = np.empty(length, np.int64)
    for v in range(length):
        quotient[v] = (v // stride) * scale
        phase[v] = v % stride
    return quotient, phase


@numba.njit(fastmath=FASTMATH, error_model="numpy", nogil=True, inline="always")
def _add_pixel(acc, taps, value, qy, ry, base, rx, stride, per):
    """Add one lit pixel's taps: (qy, ry) its row // and % stride, (base, rx) its column's."""
    row_taps = taps.shape[2]
    for i in range(per):
        a = acc[qy + i, base:base + row_taps]
        w = taps[ry + stride * (per - 1 - i), rx]
        for t in range(row_taps):
            a[t] += value * w[t]


@numba.njit(fastmath=FASTMATH, error_model="numpy", nogil=True, inline="always")
def _write_output(acc, bias_row, slope, per, channels, out_b):
    """Bias and LeakyReLU, channels last: output row i is accumulator row i + per - 1."""
    out_h, out_w, _ = out_b.shape
    row_len = out_w * channels
    first = (per - 1) * channels
    o = out_b.reshape(out_h, row_len)
    for i in range(out_h):
        # the row's part as a view: a run-time offset added to the index kept this loop from
        # vectorising
        src = acc[i + per - 1, first:first + row_len]
        dst = o[i]
        for t in range(row_len):
            s = src[t] + bias_row[t]
            dst[t] = s if s > 0 else s * slope


@numba.njit(error_model="numpy", nogil=True, inline="always")
def _accumulator(height, width, stride, per, channels):
    return np.empty(((height + stride - 1) // stride + per,
                     ((width + stride - 1) // stride + per) * channels), np.float32)


@numba.njit(fastmath=FASTMATH, error_model="numpy", nogil=True)
def _sparse_conv(patches, bits, taps, bias_row, slope, stride, max_lit, out):
    """Fill out patch by patch; False (out incomplete) once more than max_lit are lit."""
    count, height, width = patches.shape
    per = taps.shape[0] // stride
    channels = out.shape[3]
    area = height * width
    acc = _accumulator(height, width, stride, per, channels)
    qy, ry = _phases(height, stride, 1)
    qx, rx = _phases(width, stride, channels)
    full = area - area % CHUNK
    lit_pixels = 0
    for b in range(count):
        acc[:] = 0.0
        values = patches[b].reshape(area)
        lit = bits[b].reshape(area)
        for c0 in range(0, full, CHUNK):
            any_lit = np.uint32(0)
            for j in range(CHUNK):
                any_lit |= lit[c0 + j]
            if any_lit == 0:
                continue
            mask = np.uint64(0)
            for j in range(CHUNK):
                mask |= np.uint64(lit[c0 + j] != 0) << np.uint64(j)
            while mask != 0:
                low = mask & (~mask + np.uint64(1))
                mask ^= low
                pix = c0 + LOWEST_BIT[(low * DE_BRUIJN_64) >> np.uint64(58)]
                y, x = pix // width, pix % width
                _add_pixel(acc, taps, values[pix], qy[y], ry[y], qx[x], rx[x], stride, per)
                lit_pixels += 1
        for pix in range(full, area):
            if lit[pix] != 0:
                y, x = pix // width, pix % width
                _add_pixel(acc, taps, values[pix], qy[y], ry[y], qx[x], rx[x], stride, per)
                lit_pixels += 1
        if lit_pixels > max_lit * area * (b + 1):
            return False
        _write_output(acc, bias_row, slope, per, channels, out[b])
    return True


@numba.njit(fastmath=FASTMATH, error_model="numpy", nogil=True)
def _listed_conv(index, value, offsets, size, taps, bias_row, slope, stride, out):
    """Fill out as _sparse_conv does, from lit-pixel lists (``LitPatches``), in their order."""
    per = taps.shape[0] // stride
    channels = out.shape[3]
    acc = _accumulator(size, size, stride, per, channels)
    qy, ry = _phases(size, stride, 1)
    qx, rx = _phases(size, stride, channels)
    for b in range(offsets.shape[0] - 1):
        acc[:] = 0.0
        for p in range(offsets[b], offsets[b + 1]):
            y, x = index[p] // size, index[p] % size
            _add_pixel(acc, taps, value[p], qy[y], ry[y], qx[x], rx[x], stride, per)
        _write_output(acc, bias_row, slope, per, channels, out[b])


def _output(count: int, height: int, width: int, taps: np.ndarray, bias: np.ndarray,
            stride: int) -> np.ndarray:
    k = taps.shape[0]
    if min(height, width) < k:
        raise ValueError(f"map patches of {height} x {width} px are smaller than the "
                         f"{k} x {k} kernel")
    out_h, out_w = (height - k) // stride + 1, (width - k) // stride + 1
    return np.empty((count, out_h, out_w, bias.shape[0]), np.float32)


def first_conv_leaky(patches: np.ndarray, taps: np.ndarray, bias: np.ndarray, stride: int,
                     slope: float, max_lit: float = MAX_LIT_FRACTION) -> np.ndarray | None:
    """
    LeakyReLU(conv2d(patches, weight, bias, stride)) as (B, OH, OW, C), channels last.

    patches (B, H, W) float32, at least S x S; taps from ``arrange_weight``; no padding, as the
    map encoder's. None when more than ``max_lit`` of the pixels are lit (the dense convolution
    is faster there).
    """
    patches = as_kernel_array(patches)
    count, height, width = patches.shape
    out = _output(count, height, width, taps, bias, stride)
    if count and not _sparse_conv(patches, patches.view(np.uint32), taps,
                                  as_kernel_array(np.tile(bias, out.shape[2])),
                                  np.float32(slope), int(stride), float(max_lit), out):
        return None
    return out


def first_conv_leaky_listed(patches: LitPatches, taps: np.ndarray, bias: np.ndarray, stride: int,
                            slope: float) -> np.ndarray:
    """``first_conv_leaky`` of ``patches.dense()``, bit for bit, from the lit-pixel lists."""
    out = _output(len(patches), patches.size, patches.size, taps, bias, stride)
    if len(patches):
        _listed_conv(patches.index, patches.value, patches.offsets, int(patches.size), taps,
                     as_kernel_array(np.tile(bias, out.shape[2])), np.float32(slope),
                     int(stride), out)
    return out
