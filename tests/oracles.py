"""Brute-force oracles: the library's fast paths re-derived the slow, obvious way (tests only).

Each oracle tests every pair (every ray against every disk, every sample
against every sample, every pair of rays) in plain numpy or Python, and is
written independently of the code it checks (its own orthonormal frames,
its own sort), so that agreement means something.

- :func:`query_disks_bruteforce`: the pass-2 disk query, steps 1-6 (README, Method M6);
- :func:`compute_radii_bruteforce`: the disk radii, KNN and shrink (README, Method M6);
- :func:`heuristic_bruteforce`: H_p by the paper's double sum (README, Method M4).
"""

from __future__ import annotations

import math

import numpy as np

from reuse_torch.reuse.buffers import as_f64
from reuse_torch.reuse.segment_query import segment_directions
from reuse_torch.reuse.disk_query import DiskQueryResult
from reuse_torch.reuse.surface_select import (
    _TWO_PI, CONFLICT_EPS, CULLED, HITS, HULL_SHRINK, MERGED, NUM_COUNTERS, SMALL_ACCEPTED, SMALL_SURFACE_LIMIT,
    ZERO_WEIGHT,
)
from reuse_torch.reuse.radii import ANISOTROPY, K_NEIGHBOURS


# ----------------------------------------------------------------------------
# The disk query: every ray against every disk
# ----------------------------------------------------------------------------


def _bf_cone(c, U, V):
    """Angular interval (start, width) subtended from the origin by the ellipse c + [U V] unit disk,
    or None if the ellipse contains the origin. Tangents found in the ellipse's unit-circle frame."""
    mat = np.array([[U[0], V[0]], [U[1], V[1]]])
    det = mat[0, 0] * mat[1, 1] - mat[0, 1] * mat[1, 0]
    if det != 0.0:
        p = np.linalg.solve(mat, -c)  # the origin in unit-circle coordinates
        dist = math.hypot(p[0], p[1])
        if dist <= 1.0:
            return None
        alpha, half = math.atan2(p[1], p[0]), math.acos(1.0 / dist)
        pts = [c + mat @ np.array([math.cos(alpha + s * half), math.sin(alpha + s * half)]) for s in (1, -1)]
    else:  # edge-on disk: a segment
        axis = U if math.hypot(*U) >= math.hypot(*V) else V
        axis = axis / math.hypot(*axis)
        half_len = math.hypot(U @ axis, V @ axis)
        pts = [c + half_len * axis, c - half_len * axis]
    g = [math.atan2(q[1], q[0]) for q in pts]
    d = (g[1] - g[0]) % _TWO_PI
    return (g[0], d) if d <= math.pi else (g[1], _TWO_PI - d)


def _bf_covers(x, w, hs, ns, rs, fs):
    """Step 4 coverage (see `_covers`), re-derived independently for the brute force."""
    shrink = HULL_SHRINK[len(hs) - 1]
    if any(f < shrink for f in fs):
        return True
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(w, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(w, e1)
    cones = []
    for h, n, r in zip(hs, ns, rs):
        ta = np.cross(n, helper if abs(n @ helper) < 0.9 else np.array([0.0, 0.0, 1.0]))
        ta /= np.linalg.norm(ta)
        tb = np.cross(n, ta)
        c = np.array([(h - x) @ e1, (h - x) @ e2])
        cone = _bf_cone(c, shrink * r * np.array([ta @ e1, ta @ e2]), shrink * r * np.array([tb @ e1, tb @ e2]))
        if cone is None:
            return True
        cones.append(cone)
    for s0, _ in cones:  # not covered iff all cones fit in the half-turn from some cone's start
        if all((s - s0) % _TWO_PI + wd < math.pi for s, wd in cones):
            return False
    return True


def _bf_conflict(ha, na, ra, hb, nb, rb):
    d = hb - ha
    length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    u = d / length if length > 0 else np.zeros(3)
    c_a = na[0] * u[0] + na[1] * u[1] + na[2] * u[2]
    c_b = -(nb[0] * u[0] + nb[1] * u[1] + nb[2] * u[2])
    if c_a >= -CONFLICT_EPS and c_b >= -CONFLICT_EPS:
        return False
    if c_a <= CONFLICT_EPS and c_b <= CONFLICT_EPS:
        return False
    return not (abs(na[0] * d[0] + na[1] * d[1] + na[2] * d[2]) < min(ra, rb))


def query_disks_bruteforce(centres, normals, radii, origins, directions, eps: float, band=None) -> DiskQueryResult:
    """Steps 1-6 of README, Method M6, by testing every ray against every disk (O(R M), tests only);
    ``band`` [R, 2]: only disk hits with band[r, 0] < t < band[r, 1] (default: t > eps)."""
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    rad = as_f64(radii, "radii", cols=None)
    o = as_f64(origins, "origins")
    w = as_f64(directions, "directions")
    n_rays = len(o)
    ptr, idx_out, w_out = [0], [], []
    supported = np.zeros(n_rays, bool)
    ctr = np.zeros((n_rays, NUM_COUNTERS), np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        for r in range(n_rays):
            x, d = o[r], w[r]
            # step 1
            hx, hy, hz = h[:, 0] - x[0], h[:, 1] - x[1], h[:, 2] - x[2]
            num = hx * n[:, 0] + hy * n[:, 1] + hz * n[:, 2]
            den = d[0] * n[:, 0] + d[1] * n[:, 1] + d[2] * n[:, 2]
            t = num / den
            qx, qy, qz = x[0] + t * d[0] - h[:, 0], x[1] + t * d[1] - h[:, 1], x[2] + t * d[2] - h[:, 2]
            f = np.sqrt(qx * qx + qy * qy + qz * qz) / rad
            lo, hi = (eps, np.inf) if band is None else band[r]
            hit = (den != 0) & (t > lo) & (t < hi) & (f < 1.0)
            # step 2
            back = num >= 0
            z = d[0] * hx + d[1] * hy + d[2] * hz
            keep = hit & ~(back & (z < rad))
            ctr[r, HITS], ctr[r, CULLED] = hit.sum(), (hit & ~keep).sum()
            ids = sorted(np.flatnonzero(keep).tolist(), key=lambda k: (z[k], k))
            oriented = [(-n[k] if back[k] else n[k]) for k in ids]
            # steps 3-5
            accepted = None
            first = merged_from = 0
            while first < len(ids):
                end = len(ids)
                for i in range(first + 1, len(ids)):
                    if any(_bf_conflict(h[ids[j]], oriented[j], rad[ids[j]], h[ids[i]], oriented[i], rad[ids[i]])
                           for j in range(first, i)):
                        end = i
                        break
                group = ids[merged_from:end]
                if end < len(ids) and len(group) < SMALL_SURFACE_LIMIT:
                    if _bf_covers(x, d, [h[k] for k in group], [n[k] for k in group], [rad[k] for k in group],
                                  [f[k] for k in group]):
                        ctr[r, SMALL_ACCEPTED] += 1
                    else:
                        ctr[r, MERGED] += 1
                        first = end
                        continue
                total = 0.0
                for k in group:
                    total += 1.0 - f[k]
                if total > 0:
                    accepted = (group, total)
                    break
                ctr[r, ZERO_WEIGHT] += 1
                merged_from = first = end
            # step 6
            if accepted is not None:
                supported[r] = True
                group, total = accepted
                for k in group:
                    if not back[k]:
                        idx_out.append(k)
                        w_out.append((1.0 - f[k]) / total)
            ptr.append(len(idx_out))
    return DiskQueryResult.from_counters(np.array(ptr, np.int64), np.array(idx_out, np.int64),
                                         np.array(w_out, np.float64), supported, ctr, 0)


# ----------------------------------------------------------------------------
# The disk radii: all pairs for the KNN step, every segment against every disk
# ----------------------------------------------------------------------------


def compute_radii_bruteforce(centres, normals, origins, eps: float, k: int = K_NEIGHBOURS,
                             anisotropy: float = ANISOTROPY, r_max: float | None = None) -> np.ndarray:
    """The same radii by O(M^2) numpy: all pairs for the KNN step, every segment against every disk."""
    h = as_f64(centres, "centres")
    n = as_f64(normals, "normals")
    o = as_f64(origins, "origins")
    m = len(h)
    if m == 0:
        return np.zeros(0)
    k = min(int(k), m)
    # step 1: full [M, M] distance tables, k-th in (d2, index) order per row
    every = np.arange(m)
    cand = np.broadcast_to(every, (m, m))
    d2, e2 = _aniso_d2_dense(h, n, float(anisotropy) ** 2 - 1.0)
    r = np.sqrt(e2[every, np.lexsort((cand, d2), axis=-1)[:, k - 1]])
    if r_max is not None:
        r = np.minimum(r, r_max)
    r = np.maximum(r, eps)
    # step 3: segment j (rows) against disk i (columns)
    w, length = segment_directions(o, h)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = w[:, None, 0] * n[None, :, 0] + w[:, None, 1] * n[None, :, 1] + w[:, None, 2] * n[None, :, 2]
        hx, hy, hz = (h[None, :, a] - o[:, None, a] for a in range(3))
        t = (hx * n[None, :, 0] + hy * n[None, :, 1] + hz * n[None, :, 2]) / den
        qx = o[:, None, 0] + t * w[:, None, 0] - h[None, :, 0]
        qy = o[:, None, 1] + t * w[:, None, 1] - h[None, :, 1]
        qz = o[:, None, 2] + t * w[:, None, 2] - h[None, :, 2]
        dist = np.sqrt(qx * qx + qy * qy + qz * qz)
        cross = (den != 0) & (t > eps) & (t < (length - eps)[:, None]) & (dist / r[None, :] < 1.0)
    cross[every, every] = False
    shrunk = np.where(cross, dist, np.inf).min(axis=0)
    return np.maximum(np.minimum(r, shrunk), eps)


def _aniso_d2_dense(h: np.ndarray, n: np.ndarray, a2m1: float):
    """[M, M] anisotropic and Euclidean squared distances, row = the sample whose frame is used."""
    dx = h[None, :, 0] - h[:, None, 0]
    dy = h[None, :, 1] - h[:, None, 1]
    dz = h[None, :, 2] - h[:, None, 2]
    e2 = dx * dx + dy * dy + dz * dz
    dn = dx * n[:, None, 0] + dy * n[:, None, 1] + dz * n[:, None, 2]
    return e2 + a2m1 * (dn * dn), e2


# ----------------------------------------------------------------------------
# The covariance heuristic: the double sum over pairs of rays
# ----------------------------------------------------------------------------


def heuristic_bruteforce(w: np.ndarray) -> float:
    """H_p by the paper's double sum, eq. (8): sum_k sum_i sum_{j != i} w_{i,k} w_{j,k}; w [N, M]. O(N^2 M)."""
    N, M = w.shape
    total = 0.0
    for k in range(M):
        for i in range(N):
            for j in range(N):
                if i != j:
                    total += w[i, k] * w[j, k]
    return total
