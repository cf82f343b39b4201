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


@njit(cache=True)
def morton_order(pts, bits):
    """Indices [m] of pts [m, 3] in the Morton order of 2^bits cells per axis of their bounding box.

    Stable: points of one cell keep their order (a counting sort on the
    interleaved cell index, 2^(3 bits) counters, so bits <= 7).
    """
    m = pts.shape[0]
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(m):
        for a in range(3):
            lo[a], hi[a] = min(lo[a], pts[i, a]), max(hi[a], pts[i, a])
    cells = 1 << bits
    key = np.zeros(m, np.int64)
    for i in range(m):
        code = 0
        for a in range(3):
            ext = hi[a] - lo[a]
            c = int((pts[i, a] - lo[a]) / ext * cells) if ext > 0.0 else 0
            code |= _spread3(min(max(c, 0), cells - 1)) << a
        key[i] = code
    start = np.zeros(cells ** 3 + 1, np.int64)
    for i in range(m):
        start[key[i] + 1] += 1
    for c in range(cells ** 3):
        start[c + 1] += start[c]
    out = np.empty(m, np.int64)
    for i in range(m):
        out[start[key[i]]] = i
        start[key[i]] += 1
    return out
