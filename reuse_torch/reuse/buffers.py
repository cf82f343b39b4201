"""Array plumbing at the numba seam: float64 inputs, and CSR rows from capped scratch buffers.

The numba kernels of :mod:`reuse_torch.reuse.bvh` and
:mod:`reuse_torch.reuse.disk_query` write each ray's output into a row of a
fixed-capacity scratch array; a ray that overflows is re-run alone with
buffers sized from its true count. :func:`assemble_rows` turns the first run's
and the re-run's scratch into one CSR array, nothing truncated.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


def as_f64(a, name: str, cols: int | None = 3) -> np.ndarray:
    """C-contiguous float64 copy-if-needed of a numpy array or CPU torch tensor."""
    if hasattr(a, "detach"):  # torch tensor, without importing torch here
        a = a.detach().cpu().numpy()
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if cols is None:
        if a.ndim != 1:
            raise ValueError(f"{name}: expected shape [N], got {a.shape}")
    elif a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{name}: expected shape [N, {cols}], got {a.shape}")
    return a


def next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


@njit(cache=True, inline="always")
def pow2_at_least(n):
    """The smallest power of two >= n (>= 1): :func:`next_pow2` for numba kernels."""
    c = 1
    while c < n:
        c *= 2
    return c


@njit(parallel=True, cache=True)
def _scatter_rows(rows, scr_rows, ptr, scr_a, scr_b, out_a, out_b):
    """Copy scratch row scr_rows[i] into CSR row rows[i] (length from ptr)."""
    for i in prange(rows.shape[0]):
        r, s = rows[i], scr_rows[i]
        p = ptr[r]
        for k in range(ptr[r + 1] - p):
            out_a[p + k] = scr_a[s, k]
            out_b[p + k] = scr_b[s, k]


def assemble_rows(cnt, first, retry_rows, retry):
    """CSR of one batch from the first-run scratch and the retried rows' scratch.

    cnt [B]: final entry counts; first = (scr_a, scr_b) [B, cap]; retry = (scr_a, scr_b)
    [len(retry_rows), cap2]. Returns (ptr [B+1], a [nnz], b [nnz]).
    """
    ptr = np.zeros(len(cnt) + 1, np.int64)
    np.cumsum(cnt, out=ptr[1:])
    nnz = int(ptr[-1])
    out_a = np.empty(nnz, first[0].dtype)
    out_b = np.empty(nnz, first[1].dtype)
    ok = np.ones(len(cnt), bool)
    ok[retry_rows] = False
    rows = np.flatnonzero(ok)
    _scatter_rows(rows, rows, ptr, first[0], first[1], out_a, out_b)
    if len(retry_rows):
        _scatter_rows(retry_rows, np.arange(len(retry_rows)), ptr, retry[0], retry[1], out_a, out_b)
    return ptr, out_a, out_b
