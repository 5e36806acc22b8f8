"""
Compiled kernels for CPU inference (Numba): the GRU step loops of the encoder and decoder.

A GRU step at the node's batch sizes (50-200 rows, hidden 64 / 128) is one small matrix
product plus a few thousand gate evaluations. Run as PyTorch operations, each step is a dozen
dispatched tensor ops whose overhead rivals the arithmetic. Here the whole Th- or Tf-step loop is
one compiled function: each step is one BLAS product (``blas.matmul``) and one fused, vectorised
pass over the gates, with nothing in between. Gate order (r, z, n) and the update
h' = (1 - z) n + z h are those of ``nn.GRU``; ``test/accel/test_gru_kernels.py`` compares both.

Biases are folded before the loop (``weights.fold_hidden_bias``): the caller adds b_hh[r, z] to
the input projection, so a step only needs b_hh[n] separately (it sits inside r * (W_hn h + b_hn)).

tanh is Eigen's float32 rational approximation (within a few ulp of libm's, clamped where tanh
rounds to +-1) so that the gate loop vectorises; sigmoid(x) = (1 + tanh(x / 2)) / 2.
"""
from __future__ import annotations

import numba
import numpy as np

from .blas import as_kernel_array, BLAS, FASTMATH, jit, matmul


@numba.njit(fastmath=FASTMATH, error_model="numpy", inline="always")
def _tanh(x):
    x = min(max(x, np.float32(-7.90531110763549805)), np.float32(7.90531110763549805))
    x2 = x * x
    p = x2 * np.float32(-2.76076847742355e-16) + np.float32(2.00018790482477e-13)
    p = x2 * p + np.float32(-8.60467152213735e-11)
    p = x2 * p + np.float32(5.12229709037114e-08)
    p = x2 * p + np.float32(1.48572235717979e-05)
    p = x2 * p + np.float32(6.37261928875436e-04)
    p = x2 * p + np.float32(4.89352455891786e-03)
    q = x2 * np.float32(1.19825839466702e-06) + np.float32(1.18534705686654e-04)
    q = x2 * q + np.float32(2.26843463243900e-03)
    q = x2 * q + np.float32(4.89352518554385e-03)
    return x * p / q


@jit
def _gates(gi, gi_col, gi_bias, gh, b_hn, h, out):
    """
    Write the GRU update of h into out.

    The input side is gi[:, gi_col:gi_col + 3H] + gi_bias, the hidden side gh (no bias) + b_hn.

    Row views with non-negative indices keep every access a contiguous vector load (a column
    offset added to the index made Numba emit wraparound-checked gathers). r and z are
    computed for the whole row first, then n: two short dependency chains per element
    instead of one long one (r feeds n). `out` must not alias `h` (the callers alternate
    two buffers).
    """
    rows, hidden = h.shape
    half = np.float32(0.5)
    rz = np.empty(2 * hidden, np.float32)
    for i in range(rows):
        g = gi[i, gi_col:gi_col + 3 * hidden]
        q = gh[i]
        h_row = h[i]
        out_row = out[i]
        for j in range(2 * hidden):
            rz[j] = half + half * _tanh(half * (g[j] + gi_bias[j] + q[j]))
        for j in range(hidden):
            k = 2 * hidden + j
            n = _tanh(g[k] + gi_bias[k] + rz[j] * (q[k] + b_hn[j]))
            out_row[j] = n + rz[hidden + j] * (h_row[j] - n)


@jit
def _gru_last_state(steps, bias, w_hh, b_hn):
    th, rows, _ = steps.shape
    hidden = w_hh.shape[0]
    h = np.zeros((rows, hidden), np.float32)
    spare = np.empty((rows, hidden), np.float32)
    gh = np.zeros((rows, 3 * hidden), np.float32)       # W_hh h of the zero state
    for t in range(th):
        if t > 0:
            matmul(h, w_hh, gh)
        _gates(steps[t], 0, bias, gh, b_hn, h, spare)
        h, spare = spare, h
    return h


@jit
def _gru2_constant_input(gi0, w_shared, b_ih1, w_hh1, b_hn0, b_hn1, steps):
    rows = gi0.shape[0]
    hidden = w_hh1.shape[0]
    states = np.empty((steps, rows, hidden), np.float32)
    h0 = np.zeros((rows, hidden), np.float32)
    spare = np.empty((rows, hidden), np.float32)
    # [W_hh0 h0 | W_ih1 h0] of layer 1's state
    shared = np.zeros((rows, 6 * hidden), np.float32)
    gh1 = np.zeros((rows, 3 * hidden), np.float32)
    h1 = np.zeros((rows, hidden), np.float32)
    no_bias = np.zeros(3 * hidden, np.float32)
    for t in range(steps):
        # `shared` holds W_hh0 h0 in its first 3H columns
        _gates(gi0, 0, no_bias, shared, b_hn0, h0, spare)
        h0, spare = spare, h0
        matmul(h0, w_shared, shared)
        if t > 0:
            matmul(h1, w_hh1, gh1)
        _gates(shared, 3 * hidden, b_ih1, gh1, b_hn1, h1, states[t])
        h1 = states[t]
    return states


def describe() -> str:
    """One line for the node's start-up log and the bench: which GRU path CPU inference takes."""
    return f"GRU kernels: Numba {numba.__version__}, products through {BLAS}"


def gru_last_state(steps: np.ndarray, bias: np.ndarray, w_hh: np.ndarray,
                   b_hn: np.ndarray) -> np.ndarray:
    """
    Last state of a 1-layer GRU from the zero state.

    steps (Th, V, 3H): input projections W_ih x, without bias; bias (3H,) = b_ih plus b_hh in
    the r and z columns, added in the gate pass (a bias in the product of all Th V rows is one
    more pass over an array that outgrows the caches: a quarter of that product's time);
    w_hh (H, 3H) = weight_hh.T; b_hn (H,) = the n part of b_hh. Returns (V, H).
    """
    if steps.shape[1] == 0:
        return np.zeros((0, w_hh.shape[0]), np.float32)
    return _gru_last_state(*(as_kernel_array(a) for a in (steps, bias, w_hh, b_hn)))


def gru2_constant_input(gi0: np.ndarray, w_shared: np.ndarray, b_ih1: np.ndarray,
                        w_hh1: np.ndarray, b_hn0: np.ndarray, b_hn1: np.ndarray,
                        steps: int) -> np.ndarray:
    """
    Layer-2 states (steps, B, H) of a 2-layer GRU whose input is the same at every step.

    gi0 (B, 3H): layer 1's input projection with b_ih0 and b_hh0[r, z] added;
    w_shared (H, 6H) = [weight_hh_l0; weight_ih_l1].T (both act on layer 1's new state);
    b_ih1 (3H,) = b_ih1 with b_hh1[r, z] added; w_hh1 (H, 3H) = weight_hh_l1.T;
    b_hn0, b_hn1 (H,): the n parts of b_hh0 and b_hh1.
    """
    if gi0.shape[0] == 0:
        return np.zeros((steps, 0, w_hh1.shape[0]), np.float32)
    arrays = (as_kernel_array(a) for a in (gi0, w_shared, b_ih1, w_hh1, b_hn0, b_hn1))
    return _gru2_constant_input(*arrays, int(steps))
