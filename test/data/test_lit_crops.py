"""Map crops as lit-pixel lists (recog_ros/data/lit_crops.py) against the dense warp."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.common.lit_patches import LitPatches
from recog_ros.data.raster import MapRaster, PATCH_PX
from scenes import toy_map


def poses(rng, count):
    """Targets on and beside the toy road, some at its ends and outside the raster."""
    x = np.concatenate([rng.uniform(-120.0, 120.0, count), [-128.0, 128.0, 5000.0, 0.0, 0.0]])
    y = np.concatenate([rng.uniform(-40.0, 40.0, count), [0.0, 30.0, 0.0, 0.0, 1.75]])
    heading = np.concatenate([rng.uniform(-np.pi, np.pi, count), [0.0, np.pi / 2, 0.3, np.pi,
                                                                  -np.pi / 4]])
    return x, y, heading


@pytest.mark.parametrize("resolution", [0.25, 0.1, 0.5, 0.3])  # patch / raster scale 1, 2.5, 0.5
def test_listed_crops_equal_the_warp(resolution):
    raster = MapRaster.from_lanelet_map(toy_map(), resolution=resolution)
    x, y, heading = poses(np.random.default_rng(int(resolution * 100)), 60)
    matrices = raster.warp_matrices(x, y, heading)
    listed = raster.lit_crops(matrices)
    assert listed is not None and len(listed) == len(x)
    dense = raster.crops(x, y, heading)
    np.testing.assert_array_equal(listed.dense(), dense)
    assert listed.offsets[-1] == np.count_nonzero(dense) > 0
    for k in range(len(listed)):  # row-major within a patch, the dense kernel's order
        part = listed.index[listed.offsets[k]:listed.offsets[k + 1]]
        assert np.all(np.diff(part) > 0)
    assert np.all(listed.value != 0)


def test_a_patch_at_the_raster_corner_and_one_outside_it():
    raster = MapRaster.from_lanelet_map(toy_map())
    image = raster.image.copy()
    image[0, :] = image[:, -1] = 1.0  # lit up to the very edges
    edged = MapRaster(image, raster.x_min, raster.y_max, raster.resolution)
    x = np.array([edged.x_min + 1.0, edged.x_min + image.shape[1] * edged.resolution - 0.1, -1e4])
    y = np.array([edged.y_max - 0.2, edged.y_max - 3.0, 0.0])
    heading = np.array([0.7, -2.9, 0.0])
    listed = edged.lit_crops(edged.warp_matrices(x, y, heading))
    np.testing.assert_array_equal(listed.dense(), edged.crops(x, y, heading))
    assert listed.offsets[-1] - listed.offsets[-2] == 0  # the far-away target: all background


def test_filled_maps_are_left_to_the_dense_crops():
    image = np.ones((400, 400), np.float32)
    raster = MapRaster(image, 0.0, 100.0)
    matrices = raster.warp_matrices([50.0, 50.0], [50.0, 50.0], [0.0, 1.0])
    assert raster.lit_crops(matrices) is None
    image[:] = 0.0
    image[200] = 0.5  # one line: a few per cent at most
    sparse = MapRaster(image, 0.0, 100.0)
    assert sparse.lit_crops(matrices) is not None


def test_a_redrawn_raster_lists_its_pixels_again():
    raster = MapRaster.from_lanelet_map(toy_map())
    matrices = raster.warp_matrices([0.0], [0.0], [0.0])
    before = raster.lit_crops(matrices).offsets[-1]
    raster.draw(toy_map())  # the same lines again: same pixels, but the cache was cleared
    assert raster._lit is None
    assert raster.lit_crops(matrices).offsets[-1] == before


def test_lit_patches_slice_and_round_trip():
    rng = np.random.default_rng(1)
    dense = np.where(rng.random((5, 12, 12)) < 0.1, 0.5, 0.0).astype(np.float32)
    index = np.concatenate([np.flatnonzero(p) for p in dense]).astype(np.int64)
    value = np.concatenate([p.ravel()[np.flatnonzero(p)] for p in dense])
    offsets = np.concatenate([[0], np.cumsum([np.count_nonzero(p) for p in dense])])
    patches = LitPatches(index, value, offsets.astype(np.int64), 12)
    np.testing.assert_array_equal(patches.dense(), dense)
    np.testing.assert_array_equal(patches[1:4].dense(), dense[1:4])
    assert len(patches[3:3]) == 0 and patches[3:3].dense().shape == (0, 12, 12)
    with pytest.raises(ValueError):
        patches[::2]


def test_the_default_patch_size_is_the_models():
    raster = MapRaster.from_lanelet_map(toy_map())
    listed = raster.lit_crops(raster.warp_matrices([0.0], [0.0], [0.0]))
    assert listed.size == PATCH_PX and listed.dense().shape == (1, PATCH_PX, PATCH_PX)
