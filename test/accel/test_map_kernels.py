"""The first convolution over lit pixels (recog_ros/accel/map_kernels.py) against F.conv2d."""
import numpy as np
import pytest
from recog_ros.accel import map_kernels
import torch
from torch.nn import functional as F


def _reference(patches, weight, bias, stride, slope=0.1):
    x = torch.from_numpy(patches).unsqueeze(1)
    out = F.leaky_relu(F.conv2d(x, torch.from_numpy(weight), torch.from_numpy(bias), stride),
                       slope)
    return out.permute(0, 2, 3, 1).numpy()


def _patches(rng, count, height, width, lit):
    values = rng.choice(np.array([0.5, 1.0], np.float32), (count, height, width))
    return np.where(rng.random((count, height, width)) < lit, values, 0).astype(np.float32)


@pytest.mark.parametrize("count, height, width, k, stride, channels, lit", [
    (7, 160, 160, 16, 4, 8, 0.02),   # the map encoder's first layer on lane-border-like patches
    (3, 37, 41, 8, 4, 5, 0.3),      # area not a multiple of the 64-pixel chunk, odd sizes
    (2, 20, 20, 6, 2, 3, 1.0),      # every pixel lit: still exact, just not faster
    (4, 16, 16, 16, 4, 8, 0.1),     # one output pixel
])
def test_equals_dense_convolution(count, height, width, k, stride, channels, lit):
    rng = np.random.default_rng(height + k)
    patches = _patches(rng, count, height, width, lit)
    weight = rng.normal(size=(channels, 1, k, k)).astype(np.float32)
    bias = rng.normal(size=channels).astype(np.float32)
    assert map_kernels.supports(weight.shape, (stride, stride))
    got = map_kernels.first_conv_leaky(patches, map_kernels.arrange_weight(weight, stride), bias,
                                       stride, 0.1, max_lit=1.0)
    np.testing.assert_allclose(got, _reference(patches, weight, bias, stride),
                               rtol=1e-5, atol=1e-5)


def test_densely_lit_patches_are_left_to_the_dense_convolution():
    rng = np.random.default_rng(3)
    taps = map_kernels.arrange_weight(rng.normal(size=(8, 1, 16, 16)).astype(np.float32), 4)
    bias = np.zeros(8, np.float32)
    sparse = _patches(rng, 4, 160, 160, 0.02)
    dense = sparse.copy()
    dense[2] = 1.0  # one filled patch among line patches
    assert map_kernels.first_conv_leaky(sparse, taps, bias, 4, 0.1) is not None
    assert map_kernels.first_conv_leaky(dense, taps, bias, 4, 0.1) is None
    assert map_kernels.first_conv_leaky(dense, taps, bias, 4, 0.1, max_lit=1.0) is not None


def test_lines_at_the_borders_and_empty_patches():
    patches = np.zeros((3, 64, 64), np.float32)
    patches[0, 0, :] = 1.0     # top row
    patches[0, :, -1] = 0.5    # right column, the last pixel of every chunk
    patches[1, -1, -1] = 1.0   # the very last pixel
    patches[2, 5, 7] = -0.0    # negative zero counts as lit and adds nothing
    rng = np.random.default_rng(0)
    weight = rng.normal(size=(8, 1, 16, 16)).astype(np.float32)
    bias = rng.normal(size=8).astype(np.float32)
    got = map_kernels.first_conv_leaky(patches, map_kernels.arrange_weight(weight, 4), bias, 4,
                                       0.1)
    np.testing.assert_allclose(got, _reference(patches, weight, bias, 4), rtol=1e-5, atol=1e-5)


def test_a_nan_pixel_stays_visible_where_it_reaches():
    patches = np.zeros((1, 32, 32), np.float32)
    patches[0, 10, 10] = np.nan
    weight = np.ones((2, 1, 8, 8), np.float32)
    got = map_kernels.first_conv_leaky(patches, map_kernels.arrange_weight(weight, 4),
                                       np.zeros(2, np.float32), 4, 0.1)
    reference = _reference(patches, weight, np.zeros(2, np.float32), 4)
    assert np.array_equal(np.isnan(got), np.isnan(reference)) and np.isnan(got).any()


def test_what_the_kernel_does_not_take():
    assert not map_kernels.supports((8, 3, 16, 16), (4, 4))   # several input channels
    assert not map_kernels.supports((8, 1, 15, 15), (4, 4))   # stride does not divide kernel
    assert not map_kernels.supports((8, 1, 16, 16), (4, 2))
    taps = map_kernels.arrange_weight(np.zeros((8, 1, 16, 16), np.float32), 4)
    with pytest.raises(ValueError, match="smaller than the 16 x 16 kernel"):
        map_kernels.first_conv_leaky(np.zeros((1, 12, 40), np.float32), taps,
                                     np.zeros(8, np.float32), 4, 0.1)
    empty = map_kernels.first_conv_leaky(np.zeros((0, 160, 160), np.float32), taps,
                                         np.zeros(8, np.float32), 4, 0.1)
    assert empty.shape == (0, 37, 37, 8)


def _listed(patches):
    from recog_ros.common.lit_patches import LitPatches
    flat = patches.reshape(len(patches), patches.shape[1] * patches.shape[2])
    index = [np.zeros(0, np.int64)] + [np.flatnonzero(p != 0) for p in flat]
    values = [np.zeros(0, np.float32)] + [p[i] for p, i in zip(flat, index[1:])]
    offsets = np.cumsum([len(i) for i in index]).astype(np.int64)
    return LitPatches(np.concatenate(index).astype(np.int64),
                      np.concatenate(values).astype(np.float32), offsets, patches.shape[1])


@pytest.mark.parametrize("count, size, k, stride, channels, lit", [
    (6, 160, 16, 4, 8, 0.02), (3, 37, 8, 4, 5, 0.3), (2, 16, 16, 4, 8, 1.0),
    (0, 160, 16, 4, 8, 0.0)])
def test_listed_pixels_give_the_scanned_kernel_bit_for_bit(count, size, k, stride, channels,
                                                           lit):
    rng = np.random.default_rng(size + count)
    patches = _patches(rng, count, size, size, lit)
    weight = rng.normal(size=(channels, 1, k, k)).astype(np.float32)
    taps = map_kernels.arrange_weight(weight, stride)
    bias = rng.normal(size=channels).astype(np.float32)
    scanned = map_kernels.first_conv_leaky(patches, taps, bias, stride, 0.1, max_lit=1.0)
    listed = map_kernels.first_conv_leaky_listed(_listed(patches), taps, bias, stride, 0.1)
    np.testing.assert_array_equal(listed, scanned)
    if count:
        np.testing.assert_allclose(listed, _reference(patches, weight, bias, stride),
                                   rtol=1e-5, atol=1e-5)
