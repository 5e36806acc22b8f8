"""The compiled GRU loops (recog_ros/accel/gru_kernels.py) against torch.nn.GRU."""
import numpy as np
import pytest
from recog_ros.accel import blas, gru_kernels
from recog_ros.accel.weights import fold_hidden_bias
import torch


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy()


@pytest.mark.parametrize("rows, steps, hidden", [(1, 1, 8), (37, 7, 16), (214, 30, 64)])
def test_last_state_equals_nn_gru(rows, steps, hidden):
    torch.manual_seed(rows)
    gru = torch.nn.GRU(5, hidden, batch_first=True)
    x = torch.randn(rows, steps, 5) * 3  # large inputs drive the gates into saturation too
    _, reference = gru(x)
    bias, b_hn = fold_hidden_bias(gru.bias_ih_l0, gru.bias_hh_l0)
    projections = (x @ gru.weight_ih_l0.t()).transpose(0, 1)
    last = gru_kernels.gru_last_state(_numpy(projections), _numpy(bias),
                                      _numpy(gru.weight_hh_l0.t()), _numpy(b_hn))
    np.testing.assert_allclose(last, _numpy(reference[0]), rtol=1e-5, atol=2e-6)


@pytest.mark.parametrize("rows, steps, hidden", [(1, 1, 8), (50, 50, 128), (3, 12, 32)])
def test_two_layer_constant_input_equals_nn_gru(rows, steps, hidden):
    torch.manual_seed(steps)
    gru = torch.nn.GRU(6, hidden, num_layers=2, batch_first=True)
    x = torch.randn(rows, 6)
    reference, _ = gru(x.unsqueeze(1).expand(-1, steps, -1))
    bias0, b_hn0 = fold_hidden_bias(gru.bias_ih_l0, gru.bias_hh_l0)
    bias1, b_hn1 = fold_hidden_bias(gru.bias_ih_l1, gru.bias_hh_l1)
    states = gru_kernels.gru2_constant_input(
        _numpy(x @ gru.weight_ih_l0.t() + bias0),
        _numpy(torch.cat([gru.weight_hh_l0, gru.weight_ih_l1]).t()),
        _numpy(bias1), _numpy(gru.weight_hh_l1.t()), _numpy(b_hn0), _numpy(b_hn1), steps)
    assert states.shape == (steps, rows, hidden)
    np.testing.assert_allclose(states.transpose(1, 0, 2), _numpy(reference), rtol=1e-5, atol=2e-6)


def test_empty_batches_give_empty_states():
    assert gru_kernels.gru_last_state(np.zeros((4, 0, 24), np.float32),
                                      np.zeros(24, np.float32), np.zeros((8, 24), np.float32),
                                      np.zeros(8, np.float32)).shape == (0, 8)
    assert gru_kernels.gru2_constant_input(np.zeros((0, 24), np.float32),
                                           np.zeros((8, 48), np.float32),
                                           np.zeros(24, np.float32), np.zeros((8, 24), np.float32),
                                           np.zeros(8, np.float32), np.zeros(8, np.float32),
                                           5).shape == (5, 0, 8)


def test_a_nan_input_reaches_the_output_instead_of_being_clamped():
    """The fast-math flags keep NaN semantics: a NaN row stays visible, other rows unaffected."""
    steps = np.zeros((3, 2, 24), np.float32)
    steps[1, 0, 5] = np.nan
    last = gru_kernels.gru_last_state(steps, np.zeros(24, np.float32),
                                      np.full((8, 24), 0.1, np.float32),
                                      np.zeros(8, np.float32))
    assert np.isnan(last[0]).any() and np.isfinite(last[1]).all()


def test_both_matrix_product_paths_equal_numpy():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((50, 128), np.float32), rng.standard_normal((128, 384), np.float32)
    for matmul in (blas.matmul, blas.matmul_numpy):
        c = np.empty((50, 384), np.float32)
        matmul(a, b, c)
        np.testing.assert_allclose(c, a @ b, rtol=1e-4, atol=1e-4)
