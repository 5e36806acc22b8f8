"""
ReCoG's graph part on the CPU as one compiled call (Numba): the star attention, then FC3.

The two one-head GAT layers (``ReCoG.interact`` with PyG's ``GATConv``) are computed at each
target from the star graph's shape (``model.graph``): a target attends over itself, its
neighbours and its map node; a neighbour's only in-edge comes from its target, so after layer 1 it
holds its target's transformed features; the map node has no in-edge and holds the bias. Layer 2
is needed at the targets only, where every neighbour brings the same value: one term weighted by
the neighbour count. PyG's message passing over the node's shards (25-100 targets, a few
neighbours each) costs more in dispatch than in arithmetic and holds the GIL that the other
inference thread waits for; here the formulas run in one call that releases it: the products over
all rows are ``blas.matmul`` calls, the softmax over each target's few in-edges a loop over the
target's own rows. Float32 like torch; the sums run in another order, so the numbers agree with
PyG's to float32 rounding, not bit for bit (``test/accel/test_runner.py``).

The vehicle rows of a graph are contiguous, target first: ``model.graph``'s layout. The weights
come from ``weights.graph_part``.
"""
from __future__ import annotations

import numba
import numpy as np

from .blas import as_kernel_array, matmul

# without fast-math: the softmax's sums keep their order
_jit = numba.njit(error_model="numpy", cache=False, nogil=True)


@numba.njit(inline="always")
def _leaky(x, slope):
    return x if x >= 0 else x * slope


@numba.njit(inline="always")
def _dot(a, b):
    total = np.float32(0.0)
    for k in range(a.shape[0]):
        total += a[k] * b[k]
    return total


@_jit
def _graph_part(features, map_features, target_row, counts, w1t, w1_vehicle, w1_map, src1,
                dst1, b1, gat_slope1, w2t, src2, dst2, b2, gat_slope2, y_map, fc3t, fc3_b,
                slope, out):
    b = target_row.shape[0]
    f = w1t.shape[1]
    has_map = map_features.shape[0] > 0
    z = np.empty((features.shape[0], f), np.float32)
    matmul(features, w1t, z)
    source = np.empty(z.shape[0], np.float32)  # each vehicle row's score as a source
    for r in range(z.shape[0]):
        for k in range(f):
            z[r, k] += w1_vehicle[k]
        source[r] = _dot(z[r], src1)
    z_map = np.empty((map_features.shape[0], f), np.float32)
    if has_map:
        matmul(map_features, w1t, z_map)
    # layer 1 at the targets (self, neighbours, map node) and at the neighbours (their
    # target only): rows 0..b-1 and b..2b-1 of h
    h = np.empty((2 * b, f), np.float32)
    summed = np.empty(f, np.float32)
    for g in range(b):
        first, rows = target_row[g], 1 + counts[g]
        to_target = _dot(z[first], dst1)
        peak = -np.inf
        for r in range(first, first + rows):
            peak = max(peak, _leaky(source[r] + to_target, gat_slope1))
        map_logit = np.float32(0.0)
        if has_map:
            for k in range(f):
                z_map[g, k] += w1_map[k]
            map_logit = _leaky(_dot(z_map[g], src1) + to_target, gat_slope1)
            peak = max(peak, map_logit)
        summed[:] = 0.0
        total = np.float32(0.0)
        for r in range(first, first + rows):
            weight = np.exp(_leaky(source[r] + to_target, gat_slope1) - peak)
            total += weight
            for k in range(f):
                summed[k] += weight * z[r, k]
        if has_map:
            weight = np.exp(map_logit - peak)
            total += weight
            for k in range(f):
                summed[k] += weight * z_map[g, k]
        for k in range(f):
            h[g, k] = _leaky(summed[k] / total + b1[k], slope)
            h[b + g, k] = _leaky(z[first, k] + b1[k], slope)
    y = np.empty((2 * b, f), np.float32)
    matmul(h, w2t, y)
    # layer 2 at the targets: self, the neighbours (one value, counted), the map node
    g2 = np.empty((b, f), np.float32)
    for g in range(b):
        to_target = _dot(y[g], dst2)
        own = _leaky(_dot(y[g], src2) + to_target, gat_slope2)
        neighbour = _leaky(_dot(y[b + g], src2) + to_target, gat_slope2)
        peak = own
        if counts[g] > 0:
            peak = max(peak, neighbour)
        map_logit = np.float32(0.0)
        if has_map:
            map_logit = _leaky(_dot(y_map, src2) + to_target, gat_slope2)
            peak = max(peak, map_logit)
        w_own = np.exp(own - peak)
        w_neighbour = counts[g] * np.exp(neighbour - peak) if counts[g] > 0 else 0.0
        w_map = np.exp(map_logit - peak) if has_map else 0.0
        total = w_own + w_neighbour + w_map
        for k in range(f):
            value = w_own * y[g, k] + w_neighbour * y[b + g, k]
            if has_map:
                value += w_map * y_map[k]
            g2[g, k] = _leaky(value / total + b2[k], slope)
    fc3 = np.empty((b, f), np.float32)
    matmul(g2, fc3t, fc3)
    width = features.shape[1]
    for g in range(b):
        for k in range(f):
            out[g, k] = _leaky(fc3[g, k] + fc3_b[k], slope)
        for k in range(width):
            out[g, f + k] = features[target_row[g], k]


def graph_part(weights: dict, features: np.ndarray, map_features: np.ndarray | None,
               target_row: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """
    (B, 2 feature) decoder inputs ``[act(FC3(g)) || r1]``, what ``ReCoG.interact`` returns.

    features (V, feature) of the vehicle rows, map_features (B, feature) or None (GR),
    target_row (B,) each target's row, counts (B,) its neighbours (the rows after it).
    """
    f = weights["w1t"].shape[1]
    out = np.empty((len(target_row), f + features.shape[1]), np.float32)
    maps = (np.zeros((0, features.shape[1]), np.float32) if map_features is None
            else as_kernel_array(map_features))
    w = weights
    _graph_part(as_kernel_array(features), maps,
                np.ascontiguousarray(target_row, np.int64), np.ascontiguousarray(counts, np.int64),
                w["w1t"], w["w1_vehicle"], w["w1_map"], w["src1"], w["dst1"], w["b1"],
                w["gat_slope1"], w["w2t"], w["src2"], w["dst2"], w["b2"], w["gat_slope2"],
                w["y_map"], w["fc3t"], w["fc3_b"], w["slope"], out)
    return out
