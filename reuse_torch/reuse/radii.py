"""ILFR disk radii (README, Method M6, radii).

Each pass-1 sample k becomes a disk of centre h_k, normal n_k (facing its
origin o_k) and radius R_k:

1. K nearest neighbours (the sample itself included) under the anisotropic
   metric of k's tangent frame, d^2 = dx^2 + dy^2 + (a dz)^2 with z = n_k and
   a = 3; R_k is the plain 3-D distance to the farthest of them, i.e. to the
   K-th neighbour in the (d, index) order -- "farthest" is measured by the
   metric that chose them, as in the reference code;
2. optional clamp R_k <= r_max (an ablation);
3. shrink: every pass-1 segment o_j -> h_j is known to be empty, so every
   disk i != j it crosses strictly inside (eps < t < |h_j - o_j| - eps, at q
   with |q - h_i| < R_i) gets R_i = min(R_i, |q - h_i|).

Choices:

* The crossing test of step 3 uses the radii of steps 1-2 (not the ones
  being shrunk), so the result is a min over a fixed set of crossings,
  evidently independent of segment order and threads. (Shrinking in place,
  as the reference does, reaches the same minimum: a crossing it skips
  could not have lowered it.) |q - h_i| < R_i is evaluated as the pass-2
  query does, f = |q - h_i| / R_i < 1, by the same BVH traversal.
* Clamping before shrinking gives the same radii as clamping after (the min
  commutes); it only skips crossings that could not lower the result.
* Radii are floored at eps after steps 2 and 3, so disks stay > 0 with
  duplicate points, M = 1, or a segment passing through a centre; the floor
  acts only on radii that would be below eps.
* The KNN step is exact, not approximate (see `knn_radii`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from .buffers import as_f64
from .bvh import DiskBVH, build_disk_bvh, refit_disk_bvh
from .morton import morton_order
from .segment_query import query_disks_segments

K_NEIGHBOURS = 12
ANISOTROPY = 3.0
#: cap on rows x candidates handled at once (bounds the KNN temporaries)
_KNN_ENTRIES = 1 << 19
#: largest Euclidean candidate set before falling back to a per-sample ball query
_KNN_MAX_CAND = 1024
#: Euclidean candidates of the first round beyond k (of k + 4, + 8, 2k + 4, 3k + 4 the fastest on 254 k samples:
#: few rows need the 4x second round)
_KNN_FIRST_EXTRA = 8
#: Morton cells per axis (2^bits) of the KNN queries' order
KNN_ORDER_BITS = 5


@njit(cache=True, inline="always")
def _aniso_pair(h, n, i, j, a2m1):
    """(d^2, e^2): anisotropic (in i's frame) and Euclidean squared distances from sample i to j."""
    dx = h[j, 0] - h[i, 0]
    dy = h[j, 1] - h[i, 1]
    dz = h[j, 2] - h[i, 2]
    e2 = dx * dx + dy * dy + dz * dz
    dn = dx * n[i, 0] + dy * n[i, 1] + dz * n[i, 2]
    return e2 + a2m1 * (dn * dn), e2


@njit(parallel=True, cache=True)
def _kth_kernel(h, n, rows, cand, k, a2m1, out_d2, out_e2):
    """Per row b, the k-th of candidates cand[b] [C] in (d^2, index) order: out_d2[b], out_e2[b].

    A sorted buffer of the k best so far per row (insertion): C is a few
    dozen, so this beats a sort of all C.
    """
    B, C = cand.shape
    chunk = 256
    for c0 in prange((B + chunk - 1) // chunk):
        bd, be, bi = np.empty(k), np.empty(k), np.empty(k, np.int64)
        for b in range(c0 * chunk, min(B, (c0 + 1) * chunk)):
            i = rows[b]
            m = 0
            for c in range(C):
                j = cand[b, c]
                d2, e2 = _aniso_pair(h, n, i, j, a2m1)
                if m == k and (d2 > bd[k - 1] or (d2 == bd[k - 1] and j > bi[k - 1])):
                    continue
                q = m - 1 if m < k else k - 2  # the last kept entry that may move down
                while q >= 0 and (bd[q] > d2 or (bd[q] == d2 and bi[q] > j)):
                    bd[q + 1], be[q + 1], bi[q + 1] = bd[q], be[q], bi[q]
                    q -= 1
                bd[q + 1], be[q + 1], bi[q + 1] = d2, e2, j
                m = min(m + 1, k)
            out_d2[b], out_e2[b] = bd[k - 1], be[k - 1]


def _kth(h: np.ndarray, n: np.ndarray, rows: np.ndarray, cand: np.ndarray, k: int,
         a2m1: float) -> tuple[np.ndarray, np.ndarray]:
    """Per sample rows [B], the k-th of its candidates cand [B, C] (C >= k) in (d^2, index) order: (d^2 [B], e^2 [B])."""
    d2, e2 = np.empty(len(rows)), np.empty(len(rows))
    _kth_kernel(h, n, np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(cand, np.int64), int(k),
                float(a2m1), d2, e2)
    return d2, e2


def _knn_rows(tree, h, n, rows, k, n_cand, a2m1):
    """R for samples rows [B] from their n_cand Euclidean nearest, and which rows that left unsure.

    A row is sure when its k-th anisotropic distance D is below the Euclidean
    distance of its farthest candidate: the metric is >= Euclidean, so no
    non-candidate can come closer than D. Returns (R [B], D [B], unsure [B] bool).
    """
    r, d, unsure = np.empty(len(rows)), np.empty(len(rows)), np.zeros(len(rows), bool)
    step = max(1, _KNN_ENTRIES // n_cand)  # bounds the [rows, n_cand] temporaries
    for s in range(0, len(rows), step):
        sub = rows[s : s + step]
        e_dist, cand = tree.query(h[sub], k=n_cand, workers=-1)
        e_dist, cand = e_dist.reshape(len(sub), n_cand), cand.reshape(len(sub), n_cand)
        d2k, e2k = _kth(h, n, sub, cand, k, a2m1)
        r[s : s + step], d[s : s + step] = np.sqrt(e2k), np.sqrt(d2k)
        if n_cand < len(h):
            unsure[s : s + step] = ~(d[s : s + step] * (1.0 + 1e-9) < e_dist[:, -1])
    return r, d, unsure


def knn_radii(centres, normals, k: int = K_NEIGHBOURS, anisotropy: float = ANISOTROPY) -> np.ndarray:
    """Step 1: R [M], the Euclidean distance to the k-th anisotropic nearest neighbour.

    centres, normals: [M, 3]. Exact: candidates are the Euclidean nearest
    from a cKDTree, k + 8 of them, then 4x more for the rows left unsure
    (`_knn_rows`), up to _KNN_MAX_CAND; a row still unsure is redone over the
    Euclidean ball of radius D, which holds every point closer than D.
    M < k uses all M points.
    """
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    m = len(h)
    if m == 0:
        return np.zeros(0)
    k = min(int(k), m)
    a2m1 = float(anisotropy) ** 2 - 1.0
    # the sliding-midpoint tree builds 2x faster than the balanced one and queries as fast; the Morton
    # order of the queries (README, Method M6.2) makes consecutive ones share tree nodes: -35 % query time
    tree = cKDTree(h, balanced_tree=False, compact_nodes=False)
    out = np.empty(m)
    rows, n_cand = morton_order(h, KNN_ORDER_BITS), min(m, k + _KNN_FIRST_EXTRA)
    while len(rows):
        r, d, unsure = _knn_rows(tree, h, n, rows, k, n_cand, a2m1)
        out[rows] = r
        if n_cand * 4 > _KNN_MAX_CAND:
            break
        rows, n_cand = rows[unsure], min(m, 4 * n_cand)
    for i in np.flatnonzero(unsure):  # rare: only rows still unsure after _KNN_MAX_CAND candidates
        row = rows[i : i + 1]
        ball = np.asarray(tree.query_ball_point(h[row[0]], d[i] * (1.0 + 1e-9) + 1e-300), np.int64)[None, :]
        out[row] = np.sqrt(_kth(h, n, row, ball, k, a2m1)[1])
    return out


def shrink_radii(centres, normals, origins, radii, eps: float, bvh: DiskBVH | None = None) -> np.ndarray:
    """Step 3: radii [M] shrunk by the empty pass-1 segments origins [M, 3] -> centres [M, 3].

    Crossings are found by the segment query of :mod:`reuse_torch.reuse.bvh`, on
    ``bvh``, a BVH of these disks with the input radii (built here if None).
    """
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    o = as_f64(origins, "origins")
    r = as_f64(radii, "radii", cols=None).copy()
    if len(h) < 2:
        return r
    seg = query_disks_segments(build_disk_bvh(h, n, r) if bvh is None else bvh, o, h, eps)
    owner = np.repeat(np.arange(len(h)), np.diff(seg.seg_ptr))
    other = seg.disk_idx != owner  # segment j ends on disk j: never shrink a disk by its own segment
    np.minimum.at(r, seg.disk_idx[other], seg.dist[other])
    return r


def radii_and_bvh(centres, normals, origins, eps: float, k: int = K_NEIGHBOURS, anisotropy: float = ANISOTROPY,
                  r_max: float | None = None) -> tuple[np.ndarray, DiskBVH]:
    """Disk radii [M] (float64) of pass-1 samples and the BVH over the final disks.

    Steps 1-3: KNN radius, optional clamp, shrink, floor eps. centres h [M, 3],
    normals n [M, 3] unit and facing the origins o [M, 3] (numpy or torch);
    eps > 0 is the scene-scaled epsilon of the shrink step and the radius floor.
    The shrink step's BVH is refit to the final radii rather than rebuilt (same
    hits for every query, one SAH build instead of two).
    """
    if not eps > 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    o = as_f64(origins, "origins")
    if not (len(h) == len(n) == len(o)):
        raise ValueError(f"centres, normals, origins disagree on M: {len(h)}, {len(n)}, {len(o)}")
    r = knn_radii(h, n, k, anisotropy)
    if r_max is not None:
        r = np.minimum(r, r_max)
    r = np.maximum(r, eps)
    bvh = build_disk_bvh(h, n, r)
    r = np.maximum(shrink_radii(h, n, o, r, eps, bvh), eps)
    return r, refit_disk_bvh(bvh, r)


def compute_radii(centres, normals, origins, eps: float, k: int = K_NEIGHBOURS,
                  anisotropy: float = ANISOTROPY, r_max: float | None = None) -> np.ndarray:
    """Disk radii [M] (float64) of pass-1 samples: :func:`radii_and_bvh` without the BVH."""
    return radii_and_bvh(centres, normals, origins, eps, k, anisotropy, r_max)[0]
