"""Map raster values and local-crop geometry."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.data.interaction.lanelet_map import LaneletMap, MapWay
from recog_ros.data.raster import MapRaster, PATCH_PX, RESOLUTION_M
from scenes import toy_map


def one_line_map(way_type="line_thin") -> LaneletMap:
    """Make one vertical line x = 10 from y = -60 to 60, plus far corners fixing the extent."""
    line = MapWay(1, way_type, "solid", np.array([[10.0, -60.0], [10.0, 60.0]]))
    corners = MapWay(2, "virtual", "", np.array([[-60.0, -60.0], [60.0, 60.0]]))
    return LaneletMap("line", [line, corners])


def test_global_raster_values_follow_the_style_table():
    raster = MapRaster.from_lanelet_map(toy_map())
    assert raster.image.dtype == np.float32 and raster.resolution == RESOLUTION_M
    assert set(np.unique(raster.image)) == {0.0, 0.5, 1.0}
    col, row = raster.to_pixels(np.array([0.0, 0.0, 0.0]), np.array([3.5, 0.0, -3.5]))
    values = raster.image[np.rint(row).astype(int), np.rint(col).astype(int)]
    assert values.tolist() == [1.0, 0.5, 1.0]  # curbstone, dashed line_thin, curbstone
    # the virtual way at x = 0 is not drawn: between the lines the road is empty
    c, r = raster.to_pixels(0.0, 1.75)
    assert raster.image[int(np.rint(r)), int(np.rint(c))] == 0.0


@pytest.mark.parametrize("way_type, thickness",
                         [("line_thin", 1), ("line_thick", 2), ("stop_line", 3)])
def test_line_thickness(way_type, thickness):
    raster = MapRaster.from_lanelet_map(one_line_map(way_type))
    row = raster.image[raster.image.shape[0] // 2]
    assert int((row > 0).sum()) == thickness


@pytest.mark.parametrize("degrees", [0.0, 90.0, 37.0, -123.0])
def test_line_lands_on_expected_patch_pixels_after_rotation(degrees):
    raster = MapRaster.from_lanelet_map(one_line_map())
    heading = np.deg2rad(degrees)
    patch = raster.crops([0.0], [0.0], [heading])[0]
    assert patch.shape == (PATCH_PX, PATCH_PX)
    rows, cols = np.nonzero(patch)
    # pixel centres in the target frame: u forward (columns), v left (rows, top = +v)
    u = (cols + 0.5 - PATCH_PX / 2) * RESOLUTION_M
    v = (PATCH_PX / 2 - rows - 0.5) * RESOLUTION_M
    world_x = np.cos(heading) * u - np.sin(heading) * v
    assert np.abs(world_x - 10.0).max() <= 1.5 * RESOLUTION_M  # every lit pixel is on the line
    # and the line crosses the whole patch (its visible length is the patch chord)
    visible = np.hypot(np.ptp(u), np.ptp(v))
    assert visible > 25.0
    if degrees == 0.0:
        assert set(cols) == {120} and len(rows) == PATCH_PX  # 10 m ahead = 40 px right of centre
    if degrees == 90.0:
        assert set(rows) == {120} and len(cols) == PATCH_PX  # heading north: line on the right


def test_batched_crops_equal_single_crops_and_outside_is_background():
    raster = MapRaster.from_lanelet_map(toy_map())
    x, y, h = np.array([0.0, 30.0, 5000.0]), np.array([1.0, -2.0, 0.0]), np.array([0.3, -2.0, 1.0])
    batch = raster.crops(x, y, h)
    for i in range(3):
        np.testing.assert_array_equal(batch[i],
                                      raster.crops(x[i:i + 1], y[i:i + 1], h[i:i + 1])[0])
    assert batch[2].max() == 0.0 and batch[0].max() == 1.0
