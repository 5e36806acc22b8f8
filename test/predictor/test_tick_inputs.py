"""The tick's compiled input passes equal their array-operation yardsticks, bit for bit."""
import numpy as np
import pytest
from recog_ros.common.frames import NEIGHBOUR_RADIUS_M, neighbours, STEP_NS
from recog_ros.model.graph import interleave_vehicle_rows
from recog_ros.predictor.history import HistoryBuffers
from recog_ros.predictor.vehicle_rows import PendingHistories
import reference_arrays


def _tick(seed: int, objects: int = 40, targets: int = 17, th: int = 30):
    """Resampled histories with gaps, targets and their neighbour rows, as the tick has them."""
    rng = np.random.default_rng(seed)
    history = np.empty((objects, th, 5))
    history[..., :2] = (rng.uniform(-500.0, 500.0, (objects, 1, 2))
                        + rng.normal(0.0, 3.0, (objects, th, 2)))
    history[..., 2:4] = rng.normal(0.0, 8.0, (objects, th, 2))
    history[..., 4] = rng.uniform(-4.0, 4.0, (objects, th))      # yaw beyond [-pi, pi) too
    valid = rng.random((objects, th)) > 0.15                      # gaps anywhere
    valid[:, -1] = True
    valid[0] = True                                               # a full history
    valid[1, :-1] = False                                         # a single state
    history[~valid] = np.nan                                      # what resampling leaves there
    target_rows = rng.choice(objects, targets, replace=False)
    target_rows[:2] = [0, 1]
    counts = rng.integers(0, 7, targets)
    counts[3] = 0
    neighbour_rows = rng.integers(0, objects, int(counts.sum()))
    heading = rng.uniform(-np.pi, np.pi, targets)
    heading[:3] = [np.pi, -np.pi, 0.0]
    origin = history[target_rows, -1, :2]
    return history, valid, target_rows, neighbour_rows, counts, origin, heading


@pytest.mark.parametrize("dims", [2, 4, 5])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_rows_equal_the_samples_functions(seed, dims):
    args = _tick(seed)
    compiled = PendingHistories(*args)
    counts = args[4]
    for lo, hi in [(0, len(counts)), (0, 8), (8, len(counts)), (5, 6)]:
        got, got_counts = compiled.rows(lo, hi, dims)
        target, neighbour = reference_arrays.plain_rows(compiled, lo, hi)
        want = interleave_vehicle_rows(target, neighbour, counts[lo:hi], dims)
        assert got.dtype == np.float32 and got.shape == want.shape
        assert np.isfinite(got).all()
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_counts, counts[lo:hi])
        np.testing.assert_array_equal(reference_arrays.vehicle_rows(compiled, lo, hi, dims)[0],
                                      want)
        # without neighbours (R): the targets' rows alone
        np.testing.assert_array_equal(compiled.rows(lo, hi, dims, with_neighbours=False)[0],
                                      target[..., :dims].astype(np.float32))


def test_rows_are_in_the_target_frame_filled_back_and_zeroed():
    """What the rows mean, not only that both ways agree: frame, fill-back, zeroed gaps."""
    th = 4
    history = np.zeros((2, th, 5))
    history[0, :, 0] = [np.nan, 11.0, 12.0, 13.0]   # target: x forward at 10 m/s
    history[0, :, 2] = 10.0
    history[0, :, 4] = np.pi / 2
    history[1, :, 1] = [5.0, 5.0, np.nan, 5.0]      # a neighbour 5 m to the left in map
    valid = np.isfinite(history[..., 0]) & np.isfinite(history[..., 1])
    heading = np.array([np.pi / 2])                 # target faces +y
    rows = PendingHistories(history, valid, np.array([0]), np.array([1]), np.array([1]),
                            np.array([[13.0, 0.0]]), heading).rows(0, 1, 5)[0]
    # map +x is the target's right (-y local); fill-back: 10.0 m one step before 11.0 m
    np.testing.assert_allclose(rows[0, :, 1], [3.0, 2.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(rows[0, :, 3], -10.0, atol=1e-5)
    np.testing.assert_allclose(rows[0, :, 4], 0.0, atol=1e-6)
    np.testing.assert_allclose(rows[1, [0, 1, 3], 0], 5.0, atol=1e-6)   # +y map is ahead
    np.testing.assert_array_equal(rows[1, 2], 0.0)                     # the gap: zeros


def test_neighbours_are_every_object_within_the_radius_in_row_order():
    """Against all pairs: the radius inclusive, two objects on one spot, the target excluded."""
    rng = np.random.default_rng(3)
    positions = rng.uniform(0.0, 120.0, (300, 2))
    positions[1] = positions[0]                       # two objects on one spot
    positions[2] = positions[0] + [NEIGHBOUR_RADIUS_M, 0.0]   # exactly on the radius
    targets = np.concatenate([[0, 1], rng.choice(np.arange(3, 300), 60, replace=False)])
    rows, counts = neighbours(positions, targets)
    distance = np.linalg.norm(positions[targets][:, None] - positions[None], axis=-1)
    within = distance <= NEIGHBOUR_RADIUS_M
    within[np.arange(targets.size), targets] = False
    np.testing.assert_array_equal(counts, within.sum(1))
    np.testing.assert_array_equal(rows, np.nonzero(within)[1])
    assert {1, 2} <= set(rows[:counts[0]].tolist())
    empty_rows, empty_counts = neighbours(positions[:1], np.array([0]))
    assert empty_rows.size == 0 and empty_counts.tolist() == [0]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_compiled_resampling_equals_the_array_operations(seed):
    """Wrapped rings, part-filled and empty slots, gaps, grids before, inside and after."""
    rng = np.random.default_rng(seed)
    buffers = HistoryBuffers(capacity=24)
    for k in range(12):
        stamp, observed = 1_700_000_000_000_000_000, 0
        for _ in range(int(rng.integers(1, 60))):             # beyond capacity: wrapped
            stamp += int(rng.choice([STEP_NS // 3, STEP_NS, 2 * STEP_NS, 7 * STEP_NS // 10]))
            state = np.concatenate([rng.normal(0.0, 50.0, 4), rng.uniform(-4.0, 4.0, 1)])
            observed += buffers.add(f"car/{k}", "car", stamp, state) == "ok"
        assert observed
    slots = np.array(list(buffers.slot_of.values()))
    newest = int(buffers.stamps.max())
    grids = [newest - np.arange(29, -1, -1) * STEP_NS,                   # the tick's history grid
             newest + np.arange(1, 51) * STEP_NS // 2,                   # scoring's future times
             np.array([newest - 10 ** 12, newest - 10 ** 7, newest + 10 ** 13])]  # far off
    for times in grids:
        for extrapolate in (0, STEP_NS):
            got = buffers.resample(slots, times, extrapolate_ns=extrapolate)
            want = reference_arrays.resample(buffers, slots, times, extrapolate_ns=extrapolate)
            np.testing.assert_array_equal(got[1], want[1])
            np.testing.assert_array_equal(got[0], want[0])
        assert want[1].any()
    empty = buffers.resample(slots[:0], grids[0])
    assert empty[0].shape == (0, 30, 5) and empty[1].shape == (0, 30)
