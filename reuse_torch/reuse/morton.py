"""Morton order of points: neighbours in space become neighbours in a loop (README, Method M6.4, coherent order).

The exact queries of pass 1 and pass 2 (the KNN of the radii, the shrink
segments, the disk query of the reconstruction rays) answer each point or
ray on its own, so the order they run in changes their speed only. Taken in
Morton order, consecutive queries read the same tree nodes and disks while
those are still in cache.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _spread3(v):
    """The bits of v (< 2^10) spread to every third bit, for a Morton code (the usual shift-and-mask steps)."""
    v &= 0x3FF
    v = (v | (v << 16)) & 0x30000FF
    v = (v | (v << 8)) & 0x300F00F
    v = (v | (v << 4)) & 0x30C30C3
    return (v | (v << 2)) & 0x9249249


@njit(cache=True, inline="always")
def cell_code(x, y, z, lo, hi, bits):
    """The Morton code of point (x, y, z) among 2^bits cells per axis of the box lo, hi [3] (clamped to it).

    A flat axis (hi = lo) puts every point in cell 0 along it.
    """
    cells = 1 << bits
    code = 0
    for a in range(3):
        p = x if a == 0 else (y if a == 1 else z)
        ext = hi[a] - lo[a]
        c = int((p - lo[a]) / ext * cells) if ext > 0.0 else 0
        code |= _spread3(min(max(c, 0), cells - 1)) << a
    return code


@njit(cache=True)
def code_order(code, bits):
    """Indices of the entries of code [m] (int, < 2^(3 bits)) that are >= 0, in order of code; stable.

    A counting sort with 2^(3 bits) counters (so bits <= 7); a negative code
    leaves its entry out.
    """
    start = np.zeros((1 << (3 * bits)) + 1, np.int64)
    kept = 0
    for i in range(code.shape[0]):
        if code[i] >= 0:
            start[code[i] + 1] += 1
            kept += 1
    for c in range(1 << (3 * bits)):
        start[c + 1] += start[c]
    out = np.empty(kept, np.int64)
    for i in range(code.shape[0]):
        c = code[i]
        if c >= 0:
            out[start[c]] = i
            start[c] += 1
    return out


@njit(cache=True)
def morton_order(pts, bits):
    """Indices [m] of pts [m, 3] in the Morton order of 2^bits cells per axis of their bounding box (stable)."""
    m = pts.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(m):
        for a in range(3):
            lo[a], hi[a] = min(lo[a], pts[i, a]), max(hi[a], pts[i, a])
    code = np.empty(m, np.int64)
    for i in range(m):
        code[i] = cell_code(pts[i, 0], pts[i, 1], pts[i, 2], lo, hi, bits)
    return code_order(code, bits)
