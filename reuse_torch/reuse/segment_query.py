"""The segment query: every disk a segment crosses strictly inside (README, Method M6, "radii", the shrink step).

Pass 1's segments o_j -> h_j are known to be empty, so every disk one of
them crosses inside is too large (ilfr.md, "Shrink"). The query is step 1 of
the disk query (:func:`~.bvh.collect_hits`) on each segment, parallel over
segments, with rows that overflow their buffer re-run with room for all hits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .buffers import as_f64, assemble_rows, next_pow2
from .bvh import BATCH_RAYS, CHUNK, DiskBVH, collect_hits, hit_buffer


class SegmentQueryResult(NamedTuple):
    """Disks crossed strictly inside each segment (CSR, unordered within a row)."""

    seg_ptr: np.ndarray  # [S + 1] int64
    disk_idx: np.ndarray  # [nnz] int64
    t: np.ndarray  # [nnz] float64, distance along the segment
    dist: np.ndarray  # [nnz] float64, |q - h| in the disk's plane


@njit(parallel=True, cache=True, error_model="numpy")
def _segment_kernel(bvh, orig, dirs, tmin, tmax, out_idx, out_t, out_dist, out_cnt):
    """Step-1 hits with tmin < t < tmax[i] for segments [S], up to out_idx.shape[1] each; out_cnt[i] is the true count."""
    n_seg, cap = orig.shape[0], out_idx.shape[1]
    n_chunks = (n_seg + CHUNK - 1) // CHUNK
    for c in prange(n_chunks):
        hits = hit_buffer(cap)
        for s in range(c * CHUNK, min(n_seg, (c + 1) * CHUNK)):
            n_hits = collect_hits(bvh, orig[s, 0], orig[s, 1], orig[s, 2], dirs[s, 0], dirs[s, 1], dirs[s, 2],
                                  tmin, tmax[s], hits)
            out_cnt[s] = n_hits
            for i in range(min(n_hits, cap)):
                out_idx[s, i] = bvh.disk_index[hits.slot[i]]
                out_t[s, i] = hits.t[i]
                out_dist[s, i] = hits.dist[i]


def segment_directions(origins: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions [S, 3] and lengths [S] of segments origins -> ends (zero length: w = +x)."""
    d = ends - origins
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    w = np.zeros_like(d)
    w[:, 0] = 1.0
    nz = length > 0
    w[nz] = d[nz] / length[nz, None]
    return w, length


def query_disks_segments(bvh: DiskBVH, origins, ends, eps: float, *, cap: int = 64,
                         batch: int = BATCH_RAYS) -> SegmentQueryResult:
    """Every disk a segment origins [S, 3] -> ends [S, 3] crosses strictly inside.

    Crossing: eps < t < |end - origin| - eps and f = |q - h| / R < 1, with the
    radii the BVH was built with (README, Method M6, radii, the shrink step).
    Same traversal as :func:`~.disk_query.query_disks`; overflowing rows are re-run.
    """
    o = as_f64(origins, "origins")
    e = as_f64(ends, "ends")
    if o.shape != e.shape:
        raise ValueError(f"origins {o.shape} and ends {e.shape} differ")
    w, length = segment_directions(o, e)
    tmax = length - eps
    n = o.shape[0]
    counts = np.zeros(n, np.int64)
    pieces = ([], [], [])

    def run(oo, ww, tt, c):
        k = oo.shape[0]
        out_idx, out_t, out_d = np.empty((k, c), np.int64), np.empty((k, c)), np.empty((k, c))
        out_cnt = np.empty(k, np.int64)
        _segment_kernel(bvh, oo, ww, float(eps), tt, out_idx, out_t, out_d, out_cnt)
        return out_idx, out_t, out_d, out_cnt

    for b0 in range(0, n, batch):
        sl = slice(b0, min(n, b0 + batch))
        idx, tt, dd, cnt = run(o[sl], w[sl], tmax[sl], cap)
        retry_rows = np.flatnonzero(cnt > cap)
        r_idx, r_t, r_d = np.empty((0, 1), np.int64), np.empty((0, 1)), np.empty((0, 1))
        if len(retry_rows):
            c2 = next_pow2(int(cnt[retry_rows].max()))
            r_idx, r_t, r_d, r_cnt = run(o[sl][retry_rows], w[sl][retry_rows], tmax[sl][retry_rows], c2)
            if (r_cnt > c2).any():
                raise RuntimeError("segment query: a re-run segment overflowed a buffer sized from its hit count")
        # two passes of the same scatter: (idx, t) then (idx, dist)
        _, a, b = assemble_rows(cnt, (idx, tt), retry_rows, (r_idx, r_t))
        _, _, d = assemble_rows(cnt, (idx, dd), retry_rows, (r_idx, r_d))
        pieces[0].append(a)
        pieces[1].append(b)
        pieces[2].append(d)
        counts[sl] = cnt
    seg_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=seg_ptr[1:])
    cat = [np.concatenate(p) if p else np.zeros(0) for p in pieces]
    return SegmentQueryResult(seg_ptr, cat[0].astype(np.int64), cat[1], cat[2])
