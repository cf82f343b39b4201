"""ILFR pass 2: the faithful "all disks hit by a ray" query and its surface selection.

Implements the disk query of README, Method M6, steps 1-6. Step 1, every
disk the ray crosses, is the BVH traversal of :mod:`reuse_torch.reuse.bvh`;
this module sorts those hits, groups them into surfaces, selects the surface
that supports the ray and weights its disks.

Notation (shapes in brackets): M disks with centres h [M, 3], unit normals
n [M, 3] facing their pass-1 origin, radii R [M]; a ray has origin x [3] (already
offset off the surface) and unit direction w [3].

Per ray, in order:

1. every disk hit: t = ((h - x).n) / (w.n) > eps, q = x + t w,
   f = |q - h| / R < 1; back-facing if n.(h - x) >= 0;
2. depth z = w.(h - x); back-facing disks with z < R are dropped; the rest is
   sorted by (z, disk index) -- the index only breaks exact ties, so the
   result does not depend on the BVH layout;
3. front-to-back grouping into surfaces by the conflict test (`_conflict`);
4. a surface that is not the last one and holds fewer than 4 disks (counting
   the small surfaces merged into it) must cover the ray (`_covers`),
   otherwise it merges into the next surface;
5. weights (1 - f) normalised over the accepted surface, back faces included
   in the normaliser with colour 0; zero total weight moves on to the next
   surface (kept for fidelity: with f < 1 strict every weight is > 0);
6. no accepted surface: the ray is unsupported.

The output is CSR, ready for `A_{p,k}` / `B_{p,k}` accumulation (README,
Method M2): row i lists the front-facing disks of ray i's accepted surface,
front to back, with weight (1 - f_k) / sum(1 - f).

Spec choices (documented here once, tested in tests/test_disk_query.py):

* Step 3, "normals oriented toward x": a disk's normal is flipped exactly
  when the disk is back-facing by step 1's rule (n.(h - x) >= 0), so the
  two steps share one definition (they differ from "flip if n.(x - h) < 0"
  only at n.(x - h) = 0). The nearly-coplanar clause uses n_a of the disk a
  already in the surface, as Method M6 writes it (the reference code uses the
  candidate's plane; the two differ only in which normal measures the offset).
* Step 4, "projected footprints cover the ray": the reference code projects
  each disk, shrunk by 0.5/0.6/0.7 for 1/2/3 disks, onto a plane across the
  ray and asks whether the ray lies inside the convex hull of the projected
  shapes (it approximates each projected ellipse by 8 points; its per-disk
  perspective scale does not change the answer). We take the exact version
  of that test: the ray is covered iff it lies inside the
  convex hull of the union of the shrunken disks' footprints projected along
  w, i.e. iff no plane containing the ray's line has all the shrunken disks
  strictly on one side. For one disk this is exactly f < 0.5 (the ray passes
  through the shrunken disk); for 2-3 disks it also accepts rays that pass
  between the disks, inside their hull. The count of a surface includes the
  small surfaces already merged into it, and the test runs over all of them
  (as in the reference).
* Buffers: each ray collects its hits into a fixed buffer (HIT_CAP) and its
  output into another (OUT_CAP). A ray that overflows either is re-run alone
  with buffers large enough for its true hit count, which the first run
  counted; nothing is ever truncated.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..numba_math import onb
from .buffers import as_f64, assemble_rows, next_pow2
from .bvh import BATCH_RAYS, CHUNK, DiskBVH, collect_hits, hit_buffer

#: conflict test tolerance, sin(2 deg) (step 3)
CONFLICT_EPS = math.sin(math.radians(2.0))
#: surfaces with fewer disks than this need the coverage test (step 4)
SMALL_SURFACE_LIMIT = 4
#: footprint shrink for 1, 2 and 3 disks (step 4)
HULL_SHRINK = (0.5, 0.6, 0.7)
HIT_CAP = 256
OUT_CAP = 32
_TWO_PI = 2.0 * math.pi

#: the per-ray counters, columns of the kernel's ``counters`` [R, NUM_COUNTERS]:
#: disks hit (step 1), near back faces dropped (step 2), small surfaces merged into
#: the next and small surfaces that covered the ray (step 4), surfaces skipped for
#: zero weight (step 5)
HITS, CULLED, MERGED, SMALL_ACCEPTED, ZERO_WEIGHT = range(5)
NUM_COUNTERS = 5
#: the DiskQueryResult field of each counter column
COUNTER_FIELDS = ("num_hits", "num_culled", "num_merged", "num_small_accepted", "num_zero_weight")


class DiskQueryResult(NamedTuple):
    """CSR reconstruction weights of R rays, plus per-ray counters.

    Row i is ``disk_idx[ray_ptr[i]:ray_ptr[i+1]]`` (front to back) with
    ``weight[...]`` = (1 - f_k) / sum(1 - f) over the accepted surface.
    A supported ray whose accepted surface has only back faces has an empty
    row (L~ = 0), so use ``supported``, not the row length, for N_s.
    """

    ray_ptr: np.ndarray  # [R + 1] int64
    disk_idx: np.ndarray  # [nnz] int64
    weight: np.ndarray  # [nnz] float64
    supported: np.ndarray  # [R] bool
    num_hits: np.ndarray  # [R] int32, disks hit (step 1)
    num_culled: np.ndarray  # [R] int32, near back faces dropped (step 2)
    num_merged: np.ndarray  # [R] int32, small surfaces merged into the next (step 4)
    num_small_accepted: np.ndarray  # [R] int32, small surfaces that covered the ray (step 4)
    num_zero_weight: np.ndarray  # [R] int32, surfaces skipped for zero weight (step 5)
    num_retried: int  # rays re-run with larger buffers

    @staticmethod
    def from_counters(ray_ptr, disk_idx, weight, supported, counters: np.ndarray, num_retried: int) -> "DiskQueryResult":
        """The result with counters [R, NUM_COUNTERS] split into their named fields."""
        named = {name: counters[:, col].copy() for col, name in enumerate(COUNTER_FIELDS)}
        return DiskQueryResult(ray_ptr, disk_idx, weight, supported, num_retried=num_retried, **named)

    @property
    def total_hits(self) -> int:
        return int(self.num_hits.sum())

    @property
    def num_unsupported(self) -> int:
        return int((~self.supported).sum())


# ----------------------------------------------------------------------------
# Steps 2-5 on the hits of one ray
# ----------------------------------------------------------------------------


# Steps 2-5 work on the kept hits of one ray in depth order, gathered into
# ``sd`` [n, 8] = (centre 3, normal 3, radius, f) with ``sback`` [n] (back-facing)
# and ``sid`` [n] (disk index): the O(n^2) conflict tests then read contiguous rows.
_C, _N, _R, _F = 0, 3, 6, 7


@njit(cache=True)
def _conflict(sd, a, b, back_a, back_b):
    """Step 3: does candidate b conflict with disk a of the current surface? (sorted positions)

    Normals are oriented toward x (flipped for back faces); u = normalize(h_b - h_a),
    c_a = n_a.u, c_b = -n_b.u. No conflict if they face each other, both face
    away (within sin 2 deg), or b lies within min(R_a, R_b) of a's plane.
    """
    dx = sd[b, _C] - sd[a, _C]
    dy = sd[b, _C + 1] - sd[a, _C + 1]
    dz = sd[b, _C + 2] - sd[a, _C + 2]
    # the three clauses are OR-ed; the coplanar one is the cheapest and, within a wall, the usual one
    if abs(sd[a, _N] * dx + sd[a, _N + 1] * dy + sd[a, _N + 2] * dz) < min(sd[a, _R], sd[b, _R]):
        return False
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = 0.0, 0.0, 0.0  # coincident centres: c_a = c_b = 0, "facing each other"
    if length > 0.0:
        ux, uy, uz = dx / length, dy / length, dz / length
    sgn_a = -1.0 if back_a else 1.0
    sgn_b = -1.0 if back_b else 1.0
    c_a = sgn_a * sd[a, _N] * ux + sgn_a * sd[a, _N + 1] * uy + sgn_a * sd[a, _N + 2] * uz
    c_b = -(sgn_b * sd[b, _N] * ux + sgn_b * sd[b, _N + 1] * uy + sgn_b * sd[b, _N + 2] * uz)
    if c_a >= -CONFLICT_EPS and c_b >= -CONFLICT_EPS:
        return False
    return not (c_a <= CONFLICT_EPS and c_b <= CONFLICT_EPS)


#: relative rounding slack of `_one_plane` (a few hundred ulps of the largest coordinate; README, Method M6.4)
_PLANE_SLACK = 1e-13


@njit(cache=True)
def _one_plane(first, nk, sd):
    """Step 3, conservatively in O(n): do all pairs of sorted hits first..nk-1 pass the coplanar clause?

    For a pair (a, b) with d = h_b - h_a and f the normal of hit ``first``,
    |n_a . d| <= |n_f . d| + |n_a - n_f| |d| <= (max - min of n_f . h) + 2 max|n_k - n_f| max|h_k - h_f|.
    If that bound, plus rounding slack, lies below the smallest radius, every
    pair's coplanar clause holds in `_conflict` too, so no pair conflicts: the
    O(n^2) loop would return nk. Almost every scene-banded ray hits one plane.
    """
    fx, fy, fz = sd[first, _N], sd[first, _N + 1], sd[first, _N + 2]
    gx, gy, gz = sd[first, _C], sd[first, _C + 1], sd[first, _C + 2]
    lo = hi = fx * gx + fy * gy + fz * gz
    r_min, dev2, ext2, mag = sd[first, _R], 0.0, 0.0, 0.0
    for k in range(first, nk):
        p = fx * sd[k, _C] + fy * sd[k, _C + 1] + fz * sd[k, _C + 2]
        lo, hi, r_min = min(lo, p), max(hi, p), min(r_min, sd[k, _R])
        ax, ay, az = sd[k, _N] - fx, sd[k, _N + 1] - fy, sd[k, _N + 2] - fz
        bx, by, bz = sd[k, _C] - gx, sd[k, _C + 1] - gy, sd[k, _C + 2] - gz
        dev2, ext2 = max(dev2, ax * ax + ay * ay + az * az), max(ext2, bx * bx + by * by + bz * bz)
        mag = max(mag, abs(sd[k, _C]), abs(sd[k, _C + 1]), abs(sd[k, _C + 2]))
    bound = (hi - lo) + 2.0 * math.sqrt(dev2 * ext2) * (1.0 + _PLANE_SLACK) + _PLANE_SLACK * mag
    return bound < r_min


@njit(cache=True)
def _surface_end(first, nk, sd, sback):
    """Step 3: end (exclusive) of the surface that starts at sorted position ``first``."""
    if _one_plane(first, nk, sd):
        return nk
    return _first_conflict(first, nk, sd, sback)


@njit(cache=True)
def _first_conflict(first, nk, sd, sback):
    """Step 3 by its definition: the first sorted hit b > first that conflicts with one of first..b-1 (else nk)."""
    for b in range(first + 1, nk):
        for a in range(first, b):
            if _conflict(sd, a, b, sback[a], sback[b]):
                return b
    return nk


@njit(cache=True, inline="always")
def _wrap(a):
    """Angle in [0, 2 pi) for a in (-4 pi, 4 pi)."""
    while a < 0.0:
        a += _TWO_PI
    while a >= _TWO_PI:
        a -= _TWO_PI
    return a


@njit(cache=True)
def _covers(lo, hi, sd, ox, oy, oz, wx, wy, wz, arc_start, arc_width):
    """Step 4: do the shrunken footprints of sorted hits lo..hi (1-3 disks) cover the ray?

    Footprints are the disks, radii times 0.5/0.6/0.7, projected along w onto
    the plane across the ray, where the ray is the origin. Covered iff the
    origin is in the convex hull of their union: some footprint contains it
    (that is f < shrink), or the angular cones they subtend from the origin
    do not fit together in an open half-plane. arc_start, arc_width: [3] scratch.
    """
    m = hi - lo
    shrink = HULL_SHRINK[0] if m == 1 else (HULL_SHRINK[1] if m == 2 else HULL_SHRINK[2])
    for i in range(lo, hi):
        if sd[i, _F] < shrink:
            return True
    e1, e2 = onb(wx, wy, wz)
    for i in range(m):
        k = lo + i
        hx, hy, hz = sd[k, _C] - ox, sd[k, _C + 1] - oy, sd[k, _C + 2] - oz
        cx = hx * e1[0] + hy * e1[1] + hz * e1[2]
        cy = hx * e2[0] + hy * e2[1] + hz * e2[2]
        ta, tb = onb(sd[k, _N], sd[k, _N + 1], sd[k, _N + 2])
        rr = shrink * sd[k, _R]
        # footprint = c + cos(theta) U + sin(theta) V
        ux = rr * (ta[0] * e1[0] + ta[1] * e1[1] + ta[2] * e1[2])
        uy = rr * (ta[0] * e2[0] + ta[1] * e2[1] + ta[2] * e2[2])
        vx = rr * (tb[0] * e1[0] + tb[1] * e1[1] + tb[2] * e1[2])
        vy = rr * (tb[0] * e2[0] + tb[1] * e2[1] + tb[2] * e2[2])
        # tangent from the origin where cross(P, dP/dtheta) = A cos + B sin + C = 0
        big_a = cx * vy - cy * vx
        big_b = -(cx * uy - cy * ux)
        big_c = ux * vy - uy * vx
        rho = math.sqrt(big_a * big_a + big_b * big_b)
        if rho <= abs(big_c):
            return True  # origin inside this footprint (agrees with f < shrink up to rounding)
        phi = math.atan2(big_b, big_a)
        delta = math.acos(-big_c / rho)
        th1, th2 = phi + delta, phi - delta
        g1 = math.atan2(cy + math.cos(th1) * uy + math.sin(th1) * vy, cx + math.cos(th1) * ux + math.sin(th1) * vx)
        g2 = math.atan2(cy + math.cos(th2) * uy + math.sin(th2) * vy, cx + math.cos(th2) * ux + math.sin(th2) * vx)
        d = _wrap(g2 - g1)
        if d <= math.pi:  # the cone of a footprint that misses the origin is narrower than pi
            arc_start[i], arc_width[i] = g1, d
        else:
            arc_start[i], arc_width[i] = g2, _TWO_PI - d
    # the cones fit in an open half-plane iff they fit in the half-turn starting at one of their starts
    for i in range(m):
        fits = True
        for j in range(m):
            if _wrap(arc_start[j] - arc_start[i]) + arc_width[j] >= math.pi:
                fits = False
                break
        if fits:
            return False
    return True


@njit(cache=True)
def _sorted_hits(n_hits, hits, bvh, k_z, k_pos, sd, sback, sid):
    """Step 2: drop near back faces, sort by (z, disk index), gather into sd/sback/sid. Returns n kept.

    ``hits``: the ray's :class:`~reuse_torch.reuse.bvh.HitBuffer` (n_hits of
    them) in ``bvh``'s slots. k_z, k_pos: [cap] scratch. Insertion sort on the
    keys themselves: a ray has a few dozen hits, and this is the fastest sort at that size.
    """
    hit_slot, hit_f = hits.slot, hits.f
    dc, dn, dr, didx = bvh.centres, bvh.normals, bvh.radii, bvh.disk_index
    nk = 0
    for i in range(n_hits):
        slot = hit_slot[i]
        back, z = hits.back[i], hits.z[i]  # n.(h - x) >= 0 and w.(h - x), from step 1
        if back and z < dr[slot]:
            continue
        z_i, id_i = z, didx[slot]
        j = nk - 1
        while j >= 0 and (k_z[j] > z_i or (k_z[j] == z_i and sid[j] > id_i)):
            k_z[j + 1], sid[j + 1], k_pos[j + 1], sback[j + 1] = k_z[j], sid[j], k_pos[j], sback[j]
            j -= 1
        k_z[j + 1], sid[j + 1], k_pos[j + 1], sback[j + 1] = z_i, id_i, i, back
        nk += 1
    for k in range(nk):
        i = k_pos[k]
        slot = hit_slot[i]
        for a in range(3):
            sd[k, _C + a] = dc[slot, a]
            sd[k, _N + a] = dn[slot, a]
        sd[k, _R] = dr[slot]
        sd[k, _F] = hit_f[i]
    return nk


@njit(cache=True)
def _select_surface(nk, sd, sback, ox, oy, oz, wx, wy, wz, arcs, counters):
    """Steps 3-5 on the nk sorted hits of one ray.

    Returns (lo, hi, total): the accepted surface is sorted positions lo..hi
    with weight normaliser ``total``; lo = hi = -1 if unsupported (step 6).
    ``arcs`` [2, 3] is scratch for `_covers`; ``counters`` [NUM_COUNTERS] gets
    the MERGED, SMALL_ACCEPTED and ZERO_WEIGHT surfaces added.
    """
    first = 0
    merged_from = 0  # start of the small surfaces merged into the current one
    while first < nk:
        end = _surface_end(first, nk, sd, sback)
        if end < nk and end - merged_from < SMALL_SURFACE_LIMIT:
            if _covers(merged_from, end, sd, ox, oy, oz, wx, wy, wz, arcs[0], arcs[1]):
                counters[SMALL_ACCEPTED] += 1
            else:
                counters[MERGED] += 1
                first = end
                continue
        total = 0.0
        for i in range(merged_from, end):
            total += 1.0 - sd[i, _F]
        if total > 0.0:
            return merged_from, end, total
        counters[ZERO_WEIGHT] += 1
        merged_from = end
        first = end
    return -1, -1, 0.0


# ----------------------------------------------------------------------------
# Steps 1-6 over rays
# ----------------------------------------------------------------------------


@njit(parallel=True, cache=True, error_model="numpy")
def _query_kernel(bvh, orig, dirs, band, hit_cap, out_idx, out_w, out_cnt, supported, counters):
    """Steps 1-6 for rays [R] against the :class:`DiskBVH` ``bvh`` (disk hits with band[r, 0] < t < band[r, 1]),
    up to ``hit_cap`` hits and
    out_idx.shape[1] entries per ray: out_cnt[i] = number of entries, or -1 if a buffer overflowed."""
    n_rays, out_cap = orig.shape[0], out_idx.shape[1]
    n_chunks = (n_rays + CHUNK - 1) // CHUNK
    for c in prange(n_chunks):
        hits = hit_buffer(hit_cap)
        k_z = np.empty(hit_cap)
        k_pos = np.empty(hit_cap, np.int64)
        sd = np.empty((hit_cap, 8))
        sback = np.empty(hit_cap, np.bool_)
        sid = np.empty(hit_cap, np.int64)
        arcs = np.empty((2, SMALL_SURFACE_LIMIT - 1))
        for r in range(c * CHUNK, min(n_rays, (c + 1) * CHUNK)):
            ox, oy, oz = orig[r, 0], orig[r, 1], orig[r, 2]
            wx, wy, wz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
            n_hits = collect_hits(bvh, ox, oy, oz, wx, wy, wz, band[r, 0], band[r, 1], hits)
            for q in range(NUM_COUNTERS):
                counters[r, q] = 0
            counters[r, HITS] = n_hits  # on overflow, the retry sizes its buffers from this
            supported[r] = False
            if n_hits > hit_cap:
                out_cnt[r] = -1
                continue
            nk = _sorted_hits(n_hits, hits, bvh, k_z, k_pos, sd, sback, sid)
            counters[r, CULLED] = n_hits - nk
            lo, hi, total = _select_surface(nk, sd, sback, ox, oy, oz, wx, wy, wz, arcs, counters[r])
            if lo < 0:
                out_cnt[r] = 0
                continue
            supported[r] = True
            n_out = 0
            for i in range(lo, hi):
                if sback[i]:
                    continue  # colour 0: in the normaliser, not in the output
                if n_out < out_cap:
                    out_idx[r, n_out] = sid[i]
                    out_w[r, n_out] = (1.0 - sd[i, _F]) / total
                n_out += 1
            out_cnt[r] = n_out if n_out <= out_cap else -1


def _run_rays(bvh, o, w, band, hit_cap, out_cap):
    n = o.shape[0]
    out_idx = np.empty((n, out_cap), np.int64)
    out_w = np.empty((n, out_cap))
    out_cnt = np.empty(n, np.int64)
    supported = np.empty(n, np.bool_)
    counters = np.empty((n, NUM_COUNTERS), np.int64)
    _query_kernel(bvh, o, w, band, int(hit_cap), out_idx, out_w, out_cnt, supported, counters)
    return out_idx, out_w, out_cnt, supported, counters


#: the modes of the pass-2 query: the disks alone (ilfr.md, faithful) or near the ray's scene hit (README, M6.7)
QUERY_MODES = ("scene", "disks")
#: half-width of the scene-guided band, relative to the hit distance (plus 10 eps)
BAND_SLACK = 0.02


def depth_band(t_hit: np.ndarray | None, eps: float, n: int | None = None, mode: str = "scene") -> np.ndarray:
    """[R, 2] (t_min, t_max) of the disk hits a ray may use (README, Method M6.7).

    ``mode="disks"`` or ``t_hit=None``: (eps, inf), the faithful query of the
    disks alone. ``mode="scene"``: disks within
    [t (1 - s) - 10 eps, t (1 + s) + 10 eps] of the ray's own scene hit at
    distance ``t_hit`` [R] (s = :data:`BAND_SLACK`), so a ray takes the
    radiance of the surface it hits, not of disks behind that surface (where
    the surface has no disk) or of disks jutting out past a convex edge in
    front of it.
    """
    if mode not in QUERY_MODES:
        raise ValueError(f"query mode {mode!r}: expected one of {QUERY_MODES}")
    if t_hit is None or mode == "disks":
        m = n if t_hit is None else len(t_hit)
        return np.tile(np.array([eps, np.inf]), (m, 1))
    t = np.asarray(t_hit, np.float64)
    return np.stack([np.maximum(eps, t * (1 - BAND_SLACK) - 10 * eps), t * (1 + BAND_SLACK) + 10 * eps], axis=1)


def query_disks(bvh: DiskBVH, origins, directions, eps: float, *, hit_cap: int = HIT_CAP,
                out_cap: int = OUT_CAP, batch: int = BATCH_RAYS, band: np.ndarray | None = None) -> DiskQueryResult:
    """ILFR pass-2 query (README, Method M6, steps 1-6) for rays origins [R, 3], unit directions [R, 3].

    eps: the hit threshold t > eps (scene-scaled). ``band`` [R, 2]: per ray, only
    disks with band[r, 0] < t < band[r, 1] count (:func:`depth_band`; default
    (eps, inf), the faithful query). Rays run in batches of
    ``batch`` (bounded scratch memory); a ray whose hits exceed ``hit_cap`` or
    whose output exceeds ``out_cap`` is re-run with buffers sized from its
    counted hits, so the result never depends on the caps.
    """
    o = as_f64(origins, "origins")
    w = as_f64(directions, "directions")
    if o.shape != w.shape:
        raise ValueError(f"origins {o.shape} and directions {w.shape} differ")
    if len(w) and np.abs((w * w).sum(1) - 1.0).max() > 1e-6:
        raise ValueError("directions must be unit vectors (t and the depth z are distances)")
    n = o.shape[0]
    band = depth_band(None, eps, n) if band is None else np.ascontiguousarray(band, np.float64)
    supported = np.zeros(n, bool)
    counters = np.zeros((n, NUM_COUNTERS), np.int32)
    counts = np.zeros(n, np.int64)
    pieces_idx, pieces_w = [], []
    n_retried = 0
    for b0 in range(0, n, batch):
        b1 = min(n, b0 + batch)
        idx, wt, cnt, sup, ctr = _run_rays(bvh, o[b0:b1], w[b0:b1], band[b0:b1], hit_cap, out_cap)
        retry_rows = np.flatnonzero(cnt < 0)
        retry = (np.empty((0, 1), np.int64), np.empty((0, 1)))
        if len(retry_rows):
            # every hit fits now, and the output is never longer than the hits
            cap = next_pow2(max(int(ctr[retry_rows, HITS].max()), hit_cap))
            r_idx, r_w, r_cnt, r_sup, r_ctr = _run_rays(bvh, o[b0:b1][retry_rows], w[b0:b1][retry_rows],
                                                         band[b0:b1][retry_rows], cap, cap)
            if (r_cnt < 0).any():
                raise RuntimeError("disk query: a re-run ray overflowed buffers sized from its own hit count")
            cnt[retry_rows], sup[retry_rows], ctr[retry_rows] = r_cnt, r_sup, r_ctr
            retry = (r_idx, r_w)
            n_retried += len(retry_rows)
        _, a, b = assemble_rows(cnt, (idx, wt), retry_rows, retry)
        pieces_idx.append(a)
        pieces_w.append(b)
        counts[b0:b1], supported[b0:b1], counters[b0:b1] = cnt, sup, ctr
    ray_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=ray_ptr[1:])
    disk_idx = np.concatenate(pieces_idx) if pieces_idx else np.zeros(0, np.int64)
    weight = np.concatenate(pieces_w) if pieces_w else np.zeros(0)
    return DiskQueryResult.from_counters(ray_ptr, disk_idx, weight, supported, counters, n_retried)
