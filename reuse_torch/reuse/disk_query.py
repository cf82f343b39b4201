"""ILFR pass 2: the faithful "all disks hit by a ray" query and its surface selection.

Implements `ilfr.md`, "Pass 2: reconstruction ray query", steps 1-6, on a BVH
over the disks' exact bounding boxes (leaves of 16), compiled with numba and
parallel over rays: the approach design.md ("Measured on this kind of
machine") found fastest among the exact ones. The same traversal answers the
segment query that shrinks the radii (`ilfr.md`, "Disk radius"; used by
:mod:`reuse_torch.reuse.disks`).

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

The output is CSR, ready for `A_{p,k}` / `B_{p,k}` accumulation (method.md
section 2): row i lists the front-facing disks of ray i's accepted surface,
front to back, with weight (1 - f_k) / sum(1 - f).

Spec choices (documented here once, tested in tests/test_disk_query.py):

* Step 3, "normals oriented toward x": a disk's normal is flipped exactly
  when the disk is back-facing by step 1's rule (n.(h - x) >= 0), so the
  two steps share one definition (they differ from "flip if n.(x - h) < 0"
  only at n.(x - h) = 0). The nearly-coplanar clause uses n_a of the disk a
  already in the surface, as ilfr.md writes it (the reference code uses the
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
import time
from typing import NamedTuple

import numpy as np
from numba import njit, prange

#: conflict test tolerance, sin(2 deg) (ilfr.md step 3)
CONFLICT_EPS = math.sin(math.radians(2.0))
#: surfaces with fewer disks than this need the coverage test (step 4)
SMALL_SURFACE_LIMIT = 4
#: footprint shrink for 1, 2 and 3 disks (step 4)
HULL_SHRINK = (0.5, 0.6, 0.7)
LEAF_SIZE = 16
HIT_CAP = 256
OUT_CAP = 32
#: rays per driver batch: bounds the scratch memory to BATCH_RAYS * OUT_CAP entries
BATCH_RAYS = 65536
#: rays per parallel work item: buffers are allocated once per chunk, not per ray
_CHUNK = 128
#: traversal stack; a median-split BVH over M disks is at most log2(M) + 2 deep
_STACK = 128
_TWO_PI = 2.0 * math.pi


class DiskBVH(NamedTuple):
    """A BVH over disk bounding boxes, leaves of <= LEAF_SIZE disks.

    Disks are stored in leaf order ("slots"); ``disk_index[slot]`` is the
    caller's index. Node arrays have N rows; a leaf has ``left == -1`` and
    owns slots ``start .. start + count``.
    """

    node_lo: np.ndarray  # [N, 3] float64
    node_hi: np.ndarray  # [N, 3] float64
    left: np.ndarray  # [N] int64, -1 for leaves
    right: np.ndarray  # [N] int64
    start: np.ndarray  # [N] int64
    count: np.ndarray  # [N] int64
    centres: np.ndarray  # [M, 3] float64, slot order
    normals: np.ndarray  # [M, 3] float64, slot order
    radii: np.ndarray  # [M] float64, slot order
    disk_index: np.ndarray  # [M] int64, slot -> caller's disk index

    @property
    def num_disks(self) -> int:
        return int(self.radii.shape[0])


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

    @property
    def total_hits(self) -> int:
        return int(self.num_hits.sum())

    @property
    def num_unsupported(self) -> int:
        return int((~self.supported).sum())


class SegmentQueryResult(NamedTuple):
    """Disks crossed strictly inside each segment (CSR, unordered within a row)."""

    seg_ptr: np.ndarray  # [S + 1] int64
    disk_idx: np.ndarray  # [nnz] int64
    t: np.ndarray  # [nnz] float64, distance along the segment
    dist: np.ndarray  # [nnz] float64, |q - h| in the disk's plane


# ----------------------------------------------------------------------------
# Input handling
# ----------------------------------------------------------------------------


def _as_f64(a, name: str, cols: int | None = 3) -> np.ndarray:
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


# ----------------------------------------------------------------------------
# BVH construction
# ----------------------------------------------------------------------------


def disk_bounds(centres: np.ndarray, normals: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact AABBs of disks: h +- R sqrt(1 - n_axis^2) per axis. Returns (lo, hi), [M, 3] each.

    The boxes are padded by 1e-9 of the scene scale: the slab test then never
    rejects a box whose disk is hit, whatever its rounding (walls of a
    Cornell box give boxes of zero thickness).
    """
    ext = radii[:, None] * np.sqrt(np.clip(1.0 - normals * normals, 0.0, None))
    scale = (np.abs(centres).max() if len(centres) else 0.0) + (radii.max() if len(radii) else 0.0)
    pad = 1e-9 * (scale + radii[:, None]) + 1e-300
    return centres - ext - pad, centres + ext + pad


@njit(cache=True)
def _build_bvh(lo, hi, cent, leaf_size):
    """Top-down median split on the widest centroid axis. Returns node arrays and the slot order."""
    m = lo.shape[0]
    half_leaf = max(1, (leaf_size + 1) // 2)  # every split leaves >= half_leaf disks per child
    max_nodes = 2 * (m // half_leaf + 1) + 1
    node_lo = np.empty((max_nodes, 3))
    node_hi = np.empty((max_nodes, 3))
    left = np.full(max_nodes, -1, np.int64)
    right = np.full(max_nodes, -1, np.int64)
    start = np.zeros(max_nodes, np.int64)
    count = np.zeros(max_nodes, np.int64)
    order = np.arange(m)
    st_node = np.empty(_STACK, np.int64)
    st_s = np.empty(_STACK, np.int64)
    st_e = np.empty(_STACK, np.int64)
    st_node[0], st_s[0], st_e[0] = 0, 0, m
    sp, n_nodes = 1, 1
    while sp > 0:
        sp -= 1
        node, s, e = st_node[sp], st_s[sp], st_e[sp]
        cmin = np.full(3, np.inf)
        cmax = np.full(3, -np.inf)
        for a in range(3):
            node_lo[node, a] = np.inf
            node_hi[node, a] = -np.inf
        for i in range(s, e):
            d = order[i]
            for a in range(3):
                node_lo[node, a] = min(node_lo[node, a], lo[d, a])
                node_hi[node, a] = max(node_hi[node, a], hi[d, a])
                cmin[a] = min(cmin[a], cent[d, a])
                cmax[a] = max(cmax[a], cent[d, a])
        if e - s <= leaf_size:
            start[node], count[node] = s, e - s
            continue
        axis = 0
        for a in range(1, 3):
            if cmax[a] - cmin[a] > cmax[axis] - cmin[axis]:
                axis = a
        keys = np.empty(e - s)
        for i in range(s, e):
            keys[i - s] = cent[order[i], axis]
        perm = np.argsort(keys, kind="mergesort")
        seg = order[s:e].copy()
        for i in range(e - s):
            order[s + i] = seg[perm[i]]
        mid = (s + e) // 2
        lchild, rchild = n_nodes, n_nodes + 1
        n_nodes += 2
        left[node], right[node] = lchild, rchild
        st_node[sp], st_s[sp], st_e[sp] = rchild, mid, e
        st_node[sp + 1], st_s[sp + 1], st_e[sp + 1] = lchild, s, mid
        sp += 2
    return (node_lo[:n_nodes].copy(), node_hi[:n_nodes].copy(), left[:n_nodes].copy(),
            right[:n_nodes].copy(), start[:n_nodes].copy(), count[:n_nodes].copy(), order)


def build_disk_bvh(centres, normals, radii, leaf_size: int = LEAF_SIZE) -> DiskBVH:
    """BVH over disks (centres [M, 3], unit normals [M, 3], radii [M]); numpy or torch input."""
    h = _as_f64(centres, "centres")
    n = _as_f64(normals, "normals")
    r = _as_f64(radii, "radii", cols=None)
    m = h.shape[0]
    if n.shape[0] != m or r.shape[0] != m:
        raise ValueError(f"centres, normals, radii disagree on M: {m}, {n.shape[0]}, {r.shape[0]}")
    if not (np.isfinite(h).all() and np.isfinite(n).all() and np.isfinite(r).all()):
        raise ValueError("disk data must be finite")
    if (r < 0).any():
        raise ValueError("radii must be >= 0")
    if m == 0:
        z3, z1 = np.zeros((0, 3)), np.zeros(0, np.int64)
        return DiskBVH(z3, z3, z1, z1, z1, z1, z3, z3, np.zeros(0), z1)
    lo, hi = disk_bounds(h, n, r)
    node_lo, node_hi, left, right, start, count, order = _build_bvh(lo, hi, h, int(leaf_size))
    return DiskBVH(node_lo, node_hi, left, right, start, count,
                   np.ascontiguousarray(h[order]), np.ascontiguousarray(n[order]),
                   np.ascontiguousarray(r[order]), order.astype(np.int64))


# ----------------------------------------------------------------------------
# The shared traversal: every disk crossed at tmin < t < tmax (step 1)
# ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _safe_inv(d):
    # a zero direction component gives huge, not infinite, slab distances: no inf * 0 = nan
    if abs(d) > 1e-30:
        return 1.0 / d
    return 1e30 if d >= 0.0 else -1e30


@njit(cache=True, inline="always")
def _box_hit(lo, hi, node, oix, oiy, oiz, ix, iy, iz, tmax):
    """Slab test of the ray x + t w, 0 <= t <= tmax, against node's box; oi* = x * (1 / w)."""
    t0, t1 = lo[node, 0] * ix - oix, hi[node, 0] * ix - oix
    tn, tf = min(t0, t1), max(t0, t1)
    t0, t1 = lo[node, 1] * iy - oiy, hi[node, 1] * iy - oiy
    tn, tf = max(tn, min(t0, t1)), min(tf, max(t0, t1))
    t0, t1 = lo[node, 2] * iz - oiz, hi[node, 2] * iz - oiz
    tn, tf = max(tn, min(t0, t1)), min(tf, max(t0, t1))
    return max(tn, 0.0) <= min(tf, tmax)


@njit(cache=True, error_model="numpy")
def _collect_hits(node_lo, node_hi, left, right, start, count, dc, dn, dr,
                  ox, oy, oz, wx, wy, wz, tmin, tmax, stack,
                  hit_slot, hit_t, hit_f, hit_dist, cap):
    """Step 1 for one ray or segment: store up to ``cap`` hits, return the true number.

    A hit is a disk slot with tmin < t < tmax and f = |q - h| / R < 1, where
    t = ((h - x).n) / (w.n) and q = x + t w.
    """
    if node_lo.shape[0] == 0:
        return 0
    ix, iy, iz = _safe_inv(wx), _safe_inv(wy), _safe_inv(wz)
    oix, oiy, oiz = ox * ix, oy * iy, oz * iz
    n_hits = 0
    sp = 0
    if _box_hit(node_lo, node_hi, 0, oix, oiy, oiz, ix, iy, iz, tmax):
        stack[0] = 0
        sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if left[node] >= 0:
            lc, rc = left[node], right[node]
            if _box_hit(node_lo, node_hi, lc, oix, oiy, oiz, ix, iy, iz, tmax):
                stack[sp] = lc
                sp += 1
            if _box_hit(node_lo, node_hi, rc, oix, oiy, oiz, ix, iy, iz, tmax):
                stack[sp] = rc
                sp += 1
            continue
        for slot in range(start[node], start[node] + count[node]):
            nx, ny, nz = dn[slot, 0], dn[slot, 1], dn[slot, 2]
            denom = wx * nx + wy * ny + wz * nz
            t = ((dc[slot, 0] - ox) * nx + (dc[slot, 1] - oy) * ny + (dc[slot, 2] - oz) * nz) / denom
            if not (t > tmin and t < tmax) or denom == 0.0:  # w.n = 0 gives t = +-inf or nan: no hit
                continue
            qx = ox + t * wx - dc[slot, 0]
            qy = oy + t * wy - dc[slot, 1]
            qz = oz + t * wz - dc[slot, 2]
            dist = math.sqrt(qx * qx + qy * qy + qz * qz)
            f = dist / dr[slot]
            if f < 1.0:
                if n_hits < cap:
                    hit_slot[n_hits] = slot
                    hit_t[n_hits] = t
                    hit_f[n_hits] = f
                    hit_dist[n_hits] = dist
                n_hits += 1
    return n_hits


# ----------------------------------------------------------------------------
# Steps 2-5 on the hits of one ray
# ----------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _onb(nx, ny, nz):
    """Two unit tangents orthogonal to the unit vector n (Duff et al. 2017)."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx), (b, sign + ny * ny * a, -ny)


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


@njit(cache=True)
def _surface_end(first, nk, sd, sback):
    """Step 3: end (exclusive) of the surface that starts at sorted position ``first``."""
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
    e1, e2 = _onb(wx, wy, wz)
    for i in range(m):
        k = lo + i
        hx, hy, hz = sd[k, _C] - ox, sd[k, _C + 1] - oy, sd[k, _C + 2] - oz
        cx = hx * e1[0] + hy * e1[1] + hz * e1[2]
        cy = hx * e2[0] + hy * e2[1] + hz * e2[2]
        ta, tb = _onb(sd[k, _N], sd[k, _N + 1], sd[k, _N + 2])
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
def _sorted_hits(n_hits, hit_slot, hit_f, dc, dn, dr, didx, ox, oy, oz, wx, wy, wz,
                 k_z, k_pos, sd, sback, sid):
    """Step 2: drop near back faces, sort by (z, disk index), gather into sd/sback/sid. Returns n kept.

    k_z, k_pos: [cap] scratch. Insertion sort on the keys themselves:
    a ray has a few dozen hits, and this is the fastest sort at that size.
    """
    nk = 0
    for i in range(n_hits):
        slot = hit_slot[i]
        hx, hy, hz = dc[slot, 0] - ox, dc[slot, 1] - oy, dc[slot, 2] - oz
        back = hx * dn[slot, 0] + hy * dn[slot, 1] + hz * dn[slot, 2] >= 0.0
        z = wx * hx + wy * hy + wz * hz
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
    ``arcs`` [2, 3] is scratch for `_covers`; ``counters`` [5] gets merged
    (2), small accepted (3) and zero-weight (4) surfaces added.
    """
    first = 0
    merged_from = 0  # start of the small surfaces merged into the current one
    while first < nk:
        end = _surface_end(first, nk, sd, sback)
        if end < nk and end - merged_from < SMALL_SURFACE_LIMIT:
            if _covers(merged_from, end, sd, ox, oy, oz, wx, wy, wz, arcs[0], arcs[1]):
                counters[3] += 1
            else:
                counters[2] += 1
                first = end
                continue
        total = 0.0
        for i in range(merged_from, end):
            total += 1.0 - sd[i, _F]
        if total > 0.0:
            return merged_from, end, total
        counters[4] += 1
        merged_from = end
        first = end
    return -1, -1, 0.0


@njit(parallel=True, cache=True, error_model="numpy")
def _query_kernel(node_lo, node_hi, left, right, start, count, dc, dn, dr, didx,
                  orig, dirs, eps, hit_cap, out_cap, out_idx, out_w, out_cnt, supported, counters):
    """Steps 1-6 for rays [R]: out_cnt[i] = number of entries, or -1 if a buffer overflowed."""
    n_rays = orig.shape[0]
    n_chunks = (n_rays + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        stack = np.empty(_STACK, np.int64)
        hit_slot = np.empty(hit_cap, np.int64)
        hit_t = np.empty(hit_cap)
        hit_f = np.empty(hit_cap)
        hit_dist = np.empty(hit_cap)
        k_z = np.empty(hit_cap)
        k_pos = np.empty(hit_cap, np.int64)
        sd = np.empty((hit_cap, 8))
        sback = np.empty(hit_cap, np.bool_)
        sid = np.empty(hit_cap, np.int64)
        arcs = np.empty((2, SMALL_SURFACE_LIMIT - 1))
        for r in range(c * _CHUNK, min(n_rays, (c + 1) * _CHUNK)):
            ox, oy, oz = orig[r, 0], orig[r, 1], orig[r, 2]
            wx, wy, wz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
            n_hits = _collect_hits(node_lo, node_hi, left, right, start, count, dc, dn, dr,
                                   ox, oy, oz, wx, wy, wz, eps, np.inf, stack,
                                   hit_slot, hit_t, hit_f, hit_dist, hit_cap)
            for q in range(5):
                counters[r, q] = 0
            counters[r, 0] = n_hits  # on overflow, the retry sizes its buffers from this
            supported[r] = False
            if n_hits > hit_cap:
                out_cnt[r] = -1
                continue
            nk = _sorted_hits(n_hits, hit_slot, hit_f, dc, dn, dr, didx, ox, oy, oz, wx, wy, wz,
                              k_z, k_pos, sd, sback, sid)
            counters[r, 1] = n_hits - nk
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


@njit(parallel=True, cache=True, error_model="numpy")
def _segment_kernel(node_lo, node_hi, left, right, start, count, dc, dn, dr, didx,
                    orig, dirs, tmin, tmax, cap, out_idx, out_t, out_dist, out_cnt):
    """Step-1 hits with tmin < t < tmax[i] for segments [S]; out_cnt[i] is the true count."""
    n_seg = orig.shape[0]
    n_chunks = (n_seg + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        stack = np.empty(_STACK, np.int64)
        hit_slot = np.empty(cap, np.int64)
        hit_t = np.empty(cap)
        hit_f = np.empty(cap)
        hit_dist = np.empty(cap)
        for s in range(c * _CHUNK, min(n_seg, (c + 1) * _CHUNK)):
            n_hits = _collect_hits(node_lo, node_hi, left, right, start, count, dc, dn, dr,
                                   orig[s, 0], orig[s, 1], orig[s, 2], dirs[s, 0], dirs[s, 1], dirs[s, 2],
                                   tmin, tmax[s], stack, hit_slot, hit_t, hit_f, hit_dist, cap)
            out_cnt[s] = n_hits
            for i in range(min(n_hits, cap)):
                out_idx[s, i] = didx[hit_slot[i]]
                out_t[s, i] = hit_t[i]
                out_dist[s, i] = hit_dist[i]


@njit(parallel=True, cache=True)
def _scatter_rows(rows, scr_rows, ptr, scr_a, scr_b, out_a, out_b):
    """Copy scratch row scr_rows[i] into CSR row rows[i] (length from ptr)."""
    for i in prange(rows.shape[0]):
        r, s = rows[i], scr_rows[i]
        p = ptr[r]
        for k in range(ptr[r + 1] - p):
            out_a[p + k] = scr_a[s, k]
            out_b[p + k] = scr_b[s, k]


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def _bvh_args(bvh: DiskBVH):
    return (bvh.node_lo, bvh.node_hi, bvh.left, bvh.right, bvh.start, bvh.count,
            bvh.centres, bvh.normals, bvh.radii, bvh.disk_index)


def _assemble(cnt, first, retry_rows, retry):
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


# ----------------------------------------------------------------------------
# Public queries
# ----------------------------------------------------------------------------


def _run_rays(bvh, o, w, eps, hit_cap, out_cap):
    n = o.shape[0]
    out_idx = np.empty((n, out_cap), np.int64)
    out_w = np.empty((n, out_cap))
    out_cnt = np.empty(n, np.int64)
    supported = np.empty(n, np.bool_)
    counters = np.empty((n, 5), np.int64)
    _query_kernel(*_bvh_args(bvh), o, w, float(eps), int(hit_cap), int(out_cap),
                  out_idx, out_w, out_cnt, supported, counters)
    return out_idx, out_w, out_cnt, supported, counters


def query_disks(bvh: DiskBVH, origins, directions, eps: float, *, hit_cap: int = HIT_CAP,
                out_cap: int = OUT_CAP, batch: int = BATCH_RAYS) -> DiskQueryResult:
    """ILFR pass-2 query (ilfr.md steps 1-6) for rays origins [R, 3], unit directions [R, 3].

    eps: the hit threshold t > eps (scene-scaled). Rays run in batches of
    ``batch`` (bounded scratch memory); a ray whose hits exceed ``hit_cap`` or
    whose output exceeds ``out_cap`` is re-run with buffers sized from its
    counted hits, so the result never depends on the caps.
    """
    o = _as_f64(origins, "origins")
    w = _as_f64(directions, "directions")
    if o.shape != w.shape:
        raise ValueError(f"origins {o.shape} and directions {w.shape} differ")
    if len(w) and np.abs((w * w).sum(1) - 1.0).max() > 1e-6:
        raise ValueError("directions must be unit vectors (t and the depth z are distances)")
    n = o.shape[0]
    supported = np.zeros(n, bool)
    counters = np.zeros((n, 5), np.int32)
    counts = np.zeros(n, np.int64)
    pieces_idx, pieces_w = [], []
    n_retried = 0
    for b0 in range(0, n, batch):
        b1 = min(n, b0 + batch)
        idx, wt, cnt, sup, ctr = _run_rays(bvh, o[b0:b1], w[b0:b1], eps, hit_cap, out_cap)
        retry_rows = np.flatnonzero(cnt < 0)
        retry = (np.empty((0, 1), np.int64), np.empty((0, 1)))
        if len(retry_rows):
            # every hit fits now, and the output is never longer than the hits
            cap = _next_pow2(max(int(ctr[retry_rows, 0].max()), hit_cap))
            r_idx, r_w, r_cnt, r_sup, r_ctr = _run_rays(bvh, o[b0:b1][retry_rows], w[b0:b1][retry_rows],
                                                         eps, cap, cap)
            if (r_cnt < 0).any():
                raise RuntimeError("disk query: a re-run ray overflowed buffers sized from its own hit count")
            cnt[retry_rows], sup[retry_rows], ctr[retry_rows] = r_cnt, r_sup, r_ctr
            retry = (r_idx, r_w)
            n_retried += len(retry_rows)
        _, a, b = _assemble(cnt, (idx, wt), retry_rows, retry)
        pieces_idx.append(a)
        pieces_w.append(b)
        counts[b0:b1], supported[b0:b1], counters[b0:b1] = cnt, sup, ctr
    ray_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=ray_ptr[1:])
    disk_idx = np.concatenate(pieces_idx) if pieces_idx else np.zeros(0, np.int64)
    weight = np.concatenate(pieces_w) if pieces_w else np.zeros(0)
    return DiskQueryResult(ray_ptr, disk_idx, weight, supported, counters[:, 0].copy(), counters[:, 1].copy(),
                           counters[:, 2].copy(), counters[:, 3].copy(), counters[:, 4].copy(), n_retried)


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
    radii the BVH was built with (ilfr.md, "Disk radius", shrink step).
    Same traversal as :func:`query_disks`; overflowing rows are re-run.
    """
    o = _as_f64(origins, "origins")
    e = _as_f64(ends, "ends")
    if o.shape != e.shape:
        raise ValueError(f"origins {o.shape} and ends {e.shape} differ")
    w, length = segment_directions(o, e)
    tmax = length - eps
    n = o.shape[0]
    counts = np.zeros(n, np.int64)
    pieces = ([], [], [])
    args = _bvh_args(bvh)

    def run(oo, ww, tt, c):
        k = oo.shape[0]
        out_idx, out_t, out_d = np.empty((k, c), np.int64), np.empty((k, c)), np.empty((k, c))
        out_cnt = np.empty(k, np.int64)
        _segment_kernel(*args, oo, ww, float(eps), tt, int(c), out_idx, out_t, out_d, out_cnt)
        return out_idx, out_t, out_d, out_cnt

    for b0 in range(0, n, batch):
        sl = slice(b0, min(n, b0 + batch))
        idx, tt, dd, cnt = run(o[sl], w[sl], tmax[sl], cap)
        retry_rows = np.flatnonzero(cnt > cap)
        r_idx, r_t, r_d = np.empty((0, 1), np.int64), np.empty((0, 1)), np.empty((0, 1))
        if len(retry_rows):
            c2 = _next_pow2(int(cnt[retry_rows].max()))
            r_idx, r_t, r_d, r_cnt = run(o[sl][retry_rows], w[sl][retry_rows], tmax[sl][retry_rows], c2)
            if (r_cnt > c2).any():
                raise RuntimeError("segment query: a re-run segment overflowed a buffer sized from its hit count")
        # two passes of the same scatter: (idx, t) then (idx, dist)
        _, a, b = _assemble(cnt, (idx, tt), retry_rows, (r_idx, r_t))
        _, _, d = _assemble(cnt, (idx, dd), retry_rows, (r_idx, r_d))
        pieces[0].append(a)
        pieces[1].append(b)
        pieces[2].append(d)
        counts[sl] = cnt
    seg_ptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=seg_ptr[1:])
    cat = [np.concatenate(p) if p else np.zeros(0) for p in pieces]
    return SegmentQueryResult(seg_ptr, cat[0].astype(np.int64), cat[1], cat[2])


# ----------------------------------------------------------------------------
# Brute-force reference (tests only): every ray against every disk, plain Python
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


def query_disks_bruteforce(centres, normals, radii, origins, directions, eps: float) -> DiskQueryResult:
    """Steps 1-6 of ilfr.md by testing every ray against every disk (O(R M), tests only)."""
    h = _as_f64(centres, "centres")
    n = _as_f64(normals, "normals")
    rad = _as_f64(radii, "radii", cols=None)
    o = _as_f64(origins, "origins")
    w = _as_f64(directions, "directions")
    n_rays = len(o)
    ptr, idx_out, w_out = [0], [], []
    supported = np.zeros(n_rays, bool)
    ctr = np.zeros((n_rays, 5), np.int32)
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
            hit = (den != 0) & (t > eps) & (f < 1.0)
            # step 2
            back = num >= 0
            z = d[0] * hx + d[1] * hy + d[2] * hz
            keep = hit & ~(back & (z < rad))
            ctr[r, 0], ctr[r, 1] = hit.sum(), (hit & ~keep).sum()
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
                        ctr[r, 3] += 1
                    else:
                        ctr[r, 2] += 1
                        first = end
                        continue
                total = 0.0
                for k in group:
                    total += 1.0 - f[k]
                if total > 0:
                    accepted = (group, total)
                    break
                ctr[r, 4] += 1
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
    return DiskQueryResult(np.array(ptr, np.int64), np.array(idx_out, np.int64), np.array(w_out, np.float64),
                           supported, ctr[:, 0].copy(), ctr[:, 1].copy(), ctr[:, 2].copy(), ctr[:, 3].copy(),
                           ctr[:, 4].copy(), 0)


# ----------------------------------------------------------------------------
# Synthetic Cornell-like pass-1 samples and the benchmark (not a test)
# ----------------------------------------------------------------------------

#: a unit room [0, 1]^3 with two axis-aligned blocks, as (lo, hi) boxes
_BLOCKS = (((0.15, 0.0, 0.15), (0.45, 0.6, 0.45)), ((0.55, 0.0, 0.5), (0.85, 0.3, 0.8)))


def _trace_cornell_like(x, w):
    """Closest hit of rays x [R, 3] -> w [R, 3] inside the room with blocks: (t [R], normal [R, 3])."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / w
        # room interior: exit through the nearest wall
        t_room = np.where(w > 0, (1.0 - x) * inv, -x * inv)
        t_room[w == 0] = np.inf
        axis = np.argmin(t_room, axis=1)
        t_best = t_room[np.arange(len(x)), axis]
        normal = np.zeros_like(x)
        normal[np.arange(len(x)), axis] = -np.sign(w[np.arange(len(x)), axis])
        for lo, hi in _BLOCKS:
            lo, hi = np.asarray(lo), np.asarray(hi)
            t0, t1 = (lo - x) * inv, (hi - x) * inv
            tn, tf = np.minimum(t0, t1), np.maximum(t0, t1)
            t_in, t_out = tn.max(1), tf.min(1)
            hit = (t_in <= t_out) & (t_in > 1e-9) & (t_in < t_best)
            ax = np.argmax(tn, axis=1)
            t_best = np.where(hit, t_in, t_best)
            nb = np.zeros_like(x)
            nb[np.arange(len(x)), ax] = -np.sign(w[np.arange(len(x)), ax])
            normal = np.where(hit[:, None], nb, normal)
    return t_best, normal


def cosine_directions(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Cosine-weighted unit directions [R, 3] about unit normals [R, 3]."""
    u1, u2 = rng.random(len(normal)), rng.random(len(normal))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], 1)
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t = np.cross(normal, helper)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(normal, t)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * normal


def cornell_like_points(num: int, rng: np.random.Generator, eps: float = 1e-4):
    """Primary points on a Cornell-like room: visible points seen from a camera in front.

    Returns (points [num, 3], normals [num, 3]), points offset by eps along the normal.
    """
    cam = np.array([0.5, 0.5, -1.0])
    target = np.stack([rng.random(num), rng.random(num), np.ones(num)], 1)
    d = target - cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    start = cam + d * ((0.0 - cam[2]) / d[:, 2])[:, None]  # enter the room through its open z = 0 face
    t, nrm = _trace_cornell_like(start, d)
    return start + t[:, None] * d + eps * nrm, nrm


def cornell_like_samples(num_disks: int, seed: int = 0):
    """Pass-1 samples in the Cornell-like room (ilfr.md pass 1, steps 1-2, geometry only).

    Returns (centres h [M, 3], normals n [M, 3] facing o, origins o [M, 3]).
    """
    rng = np.random.default_rng(seed)
    o, n_o = cornell_like_points(num_disks, rng)
    w = cosine_directions(n_o, rng)
    t, n_h = _trace_cornell_like(o, w)
    return o + t[:, None] * w, n_h, o


def benchmark_query(num_disks: int = 65536, num_rays: int = 1 << 20, seed: int = 0) -> dict:
    """Time the pass-2 query on a Cornell-like setting; prints and returns rays/s and counters."""
    from reuse_torch.reuse.disks import compute_radii  # local: disks imports this module

    eps = 1e-3 * math.sqrt(3.0) / 1.7
    h, n, o = cornell_like_samples(num_disks, seed)
    t0 = time.perf_counter()
    radii = compute_radii(h, n, o, eps)
    t_radii = time.perf_counter() - t0
    t0 = time.perf_counter()
    bvh = build_disk_bvh(h, n, radii)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 1)
    x, nx = cornell_like_points(num_rays, rng, eps)
    w = cosine_directions(nx, rng)
    query_disks(bvh, x[:1024], w[:1024], eps)  # warm the numba cache
    t0 = time.perf_counter()
    res = query_disks(bvh, x, w, eps)
    t_query = time.perf_counter() - t0
    stats = {
        "num_disks": num_disks, "num_rays": num_rays,
        "rays_per_s": num_rays / t_query,
        "radii_s": t_radii, "build_s": t_build, "query_s": t_query,
        "hits_per_ray": res.total_hits / num_rays,
        "culled_per_ray": float(res.num_culled.mean()),
        "entries_per_ray": len(res.weight) / num_rays,
        "unsupported_frac": res.num_unsupported / num_rays,
        "retried": res.num_retried,
    }
    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items()))
    return stats
