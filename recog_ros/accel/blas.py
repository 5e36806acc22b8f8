"""
The one matrix product of the compiled kernels: float32 C = A @ B, callable from Numba code.

A kernel's products are small (25-200 rows, 64-768 columns) and many (one per GRU step); called
from compiled code they skip torch's dispatch and keep the GIL released. The product goes to the
Fortran ``sgemm_`` that torch's CPU library exports from its MKL (the same BLAS torch itself
uses); a torch build without that symbol gets NumPy's BLAS, decided once at import.
"""
from __future__ import annotations

import ctypes
import os

import numba
import numpy as np

#: fast-math without the no-NaN / no-inf assumptions, so bad values stay visible
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}
#: how every kernel is compiled: no GIL, NumPy's error model (no division checks)
jit = numba.njit(fastmath=FASTMATH, error_model="numpy", cache=False, nogil=True)


def _torch_sgemm():
    """Return the Fortran ``sgemm_`` that torch's CPU library exports from its MKL, or None."""
    import torch
    path = os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")
    try:
        function = ctypes.CDLL(path).sgemm_
    except (OSError, AttributeError):
        return None
    function.restype = None
    function.argtypes = [ctypes.c_void_p] * 13
    return function


_SGEMM = _torch_sgemm()
BLAS = "MKL sgemm (torch)" if _SGEMM is not None else "NumPy BLAS"


@jit
def matmul_numpy(a, b, c):
    """Compute c = a @ b through NumPy's BLAS (for a torch build without an exported sgemm)."""
    np.dot(a, b, c)


if _SGEMM is not None:
    @jit
    def matmul_mkl(a, b, c):
        """Compute c = a @ b for C-contiguous float32 matrices: column-major, c^T = b^T a^T."""
        m, k = a.shape
        n = b.shape[1]
        # m, n, k, lda, ldb, ldc as sgemm sees them
        dims = np.array([n, m, k, n, k, n], np.int32)
        scale = np.array([1.0, 0.0], np.float32)       # alpha, beta
        no_transpose = np.array([78, 78], np.uint8)     # "NN"
        _SGEMM(no_transpose.ctypes.data, no_transpose.ctypes.data,
               dims[0:].ctypes.data, dims[1:].ctypes.data, dims[2:].ctypes.data,
               scale.ctypes.data, b.ctypes.data, dims[3:].ctypes.data,
               a.ctypes.data, dims[4:].ctypes.data,
               scale[1:].ctypes.data, c.ctypes.data, dims[5:].ctypes.data)
    matmul = matmul_mkl
else:
    matmul = matmul_numpy


def as_kernel_array(array: np.ndarray) -> np.ndarray:
    """C-contiguous float32, what every kernel takes (no copy when it already is)."""
    return np.ascontiguousarray(array, dtype=np.float32)


def tensor_kernel_array(tensor) -> np.ndarray:
    """Return a torch tensor as the kernels take it: ``as_kernel_array`` of its data."""
    return as_kernel_array(tensor.detach().numpy())
