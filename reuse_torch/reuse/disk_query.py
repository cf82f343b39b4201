"""ILFR pass 2: the faithful "all disks hit by a ray" query and its surface selection.

Implements the disk query of README, Method M6, steps 1-6. Step 1, every
disk the ray crosses, is the BVH traversal of :mod:`reuse_torch.reuse.bvh`;
steps 2-5, which sort those hits, group them into surfaces and select the
surface that supports the ray, are :mod:`reuse_torch.reuse.surface_select`
(and, where it builds, the native kernel of ``native/disk_walk.c``, one call
per ray: :func:`query_ray`); this module weights the selected disks and runs
the query over rays.

Notation (shapes in brackets): M disks with centres h [M, 3], unit normals
n [M, 3] facing their pass-1 origin, radii R [M]; a ray has origin x [3] (already
offset off the surface) and unit direction w [3].

Per ray, in order:

1. every disk hit: t = ((h - x).n) / (w.n) > eps, q = x + t w,
   f = |q - h| / R < 1; back-facing if n.(h - x) >= 0;
2. depth z = w.(h - x); back-facing disks with z < R are dropped; the rest is
   sorted by (z, disk index) -- the index only breaks exact ties, so the
   result does not depend on the BVH layout;
3. front-to-back grouping into surfaces by the conflict test (`surface_select._conflict`);
4. a surface that is not the last one and holds fewer than 4 disks (counting
   the small surfaces merged into it) must cover the ray (`surface_select._covers`),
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

from ..native import call_kernel, data_address
from .buffers import as_f64, assemble_rows, next_pow2
from .bvh import (BATCH_RAYS, CHUNK, DiskBVH, HitBuffer, collect_hits, collect_hits_binary, hit_buffer, ray_record,
                  record_matches)
from .surface_select import (_PLANE_SLACK, _TWO_PI, CONFLICT_EPS, CULLED, HITS, HULL_SHRINK, MERGED, NUM_COUNTERS,
                             SMALL_ACCEPTED, SMALL_SURFACE_LIMIT, ZERO_WEIGHT, _F, _select_surface, _sorted_hits)
from .wide_bvh import (IO_ARCS, IO_CONST, IO_FIELDS, IO_KPOS, IO_KZ, IO_LIST_BOX, IO_LIST_CAP, IO_LIST_LEAF,
                       IO_LIST_N, IO_LIST_OF, IO_LIST_TREE, IO_QUERY_FIELDS, IO_RESULT, IO_SBACK, IO_SD, IO_SID,
                       IO_TOTAL, WALK_LEAVES_FN, WALK_QUERY_FN, WALK_SCAN_FN)

HIT_CAP = 256
OUT_CAP = 32
#: rays per batch of :func:`leaf_list`: consecutive rays of the coherent order share one list of leaves
#: (README, Method M13, "leaf lists"; 16 to 128 are within 5 % of each other on a captured block, 64 the fastest)
LIST_RAYS = 64
#: leaves a list holds (a multiple of 4: the list's boxes are rows of four lanes); a batch whose box overlaps more
#: walks (at 256x256, M_p = 4 a batch of 64 rays lists 44 leaves on average, 1 % of batches more than 170)
LIST_CAP = 256
assert LIST_CAP % 4 == 0
#: the batch box's padding relative to the size of its coordinates: the slab test's rounding moves a segment by
#: a few units in the last place (2^-52 relative), so a leaf whose box test passes overlaps the padded box
LIST_PAD = 1e-6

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


#: the native kernel's constants, in the order of ``native/disk_walk.c``'s C_* (numba freezes them into this
#: file's cached kernels: after changing one in surface_select.py, run ``make clean-cache``)
QUERY_CONSTANTS = (CONFLICT_EPS, _PLANE_SLACK, *HULL_SHRINK, math.pi, _TWO_PI, float(SMALL_SURFACE_LIMIT))
#: the native kernel's per-ray results, columns of ``QueryBuffer.result``
RESULT_KEPT, RESULT_LO, RESULT_HI, RESULT_MERGED, RESULT_SMALL_ACCEPTED, RESULT_ZERO_WEIGHT = range(6)
RESULT_FIELDS = 6


class QueryBuffer(NamedTuple):
    """One ray's query scratch: its :class:`~.bvh.HitBuffer` ``hits`` (step 1) and the arrays of steps 2-5.

    ``sd`` [cap, 8] = (centre 3, normal 3, R, f), ``sback`` [cap], ``sid``
    [cap] (disk index): the kept hits in depth order (step 2); ``k_z``,
    ``k_pos`` [cap]: the sort's scratch; ``arcs`` [2, 3]: `_covers`' scratch.
    ``consts``, ``result`` [6] int64 and ``total`` [1] are the native kernel's
    constants and answers, ``io`` its record (the hit buffer's, then these arrays' addresses);
    ``list_*`` and ``box`` hold the leaf list of :func:`leaf_list`.
    """

    hits: HitBuffer
    sd: np.ndarray
    sback: np.ndarray
    sid: np.ndarray
    k_z: np.ndarray
    k_pos: np.ndarray
    arcs: np.ndarray
    consts: np.ndarray
    result: np.ndarray
    total: np.ndarray
    list_box: np.ndarray  # [LIST_CAP / 4, 24]: the leaf list's boxes, four lanes per row as a wide node's
    list_leaf: np.ndarray  # [LIST_CAP] int64: its binary leaves
    list_of: np.ndarray  # [6]: the box it was made for (lo x, y, z, hi x, y, z), kept by the kernel
    box: np.ndarray  # [6]: the box the next list is made for (:func:`batch_box` writes it), the kernel's argument
    io: np.ndarray  # [IO_QUERY_FIELDS] int64


@njit(cache=True)
def query_buffer(cap):
    """A :class:`QueryBuffer` for up to ``cap`` hits (allocated once per chunk of rays, inside the kernels).

    One record serves both kernels: the hit buffer's ``io`` is a view of the first IO_FIELDS entries of this
    buffer's, so a change to one (a smaller stack capacity, say) is a change to both. (numba caches this function
    by this file's stamp: a change to :class:`~.bvh.HitBuffer` must touch this file.)
    """
    h = hit_buffer(cap)
    io = np.empty(IO_QUERY_FIELDS, np.int64)
    io[:IO_FIELDS] = h.io
    hits = HitBuffer(h.stack, h.slot, h.t, h.f, h.dist, h.z, h.back, h.ray, io[:IO_FIELDS])
    sd, sback, sid, k_z, k_pos = (np.empty((cap, 8)), np.empty(cap, np.bool_), np.empty(cap, np.int64), np.empty(cap),
                                  np.empty(cap, np.int64))
    arcs, consts = np.empty((2, SMALL_SURFACE_LIMIT - 1)), np.array(QUERY_CONSTANTS)
    result, total = np.zeros(RESULT_FIELDS, np.int64), np.zeros(1)
    io[IO_SD], io[IO_SBACK], io[IO_SID] = sd.ctypes.data, sback.ctypes.data, sid.ctypes.data
    io[IO_KZ], io[IO_KPOS], io[IO_ARCS] = k_z.ctypes.data, k_pos.ctypes.data, arcs.ctypes.data
    io[IO_CONST], io[IO_RESULT], io[IO_TOTAL] = consts.ctypes.data, result.ctypes.data, total.ctypes.data
    list_box, list_leaf, list_of = np.zeros((LIST_CAP // 4, 24)), np.zeros(LIST_CAP, np.int64), np.zeros(6)
    io[IO_LIST_BOX], io[IO_LIST_LEAF], io[IO_LIST_N], io[IO_LIST_CAP] = (list_box.ctypes.data, list_leaf.ctypes.data,
                                                                         -1, LIST_CAP)
    io[IO_LIST_OF], io[IO_LIST_TREE] = list_of.ctypes.data, 0
    return QueryBuffer(hits, sd, sback, sid, k_z, k_pos, arcs, consts, result, total, list_box, list_leaf, list_of,
                       np.zeros(6), io)


@njit(cache=True, inline="always")
def has_native_query(bvh):
    """Does the native kernel answer ``bvh``'s queries? (It built, and ``bvh.walk`` is the tree's own record.)"""
    return bvh.walk[WALK_QUERY_FN] != 0 and record_matches(bvh)


@njit(cache=True, inline="always")
def native_query(fn, walk_addr, ray, io_addr, ox, oy, oz, wx, wy, wz, tmin, tmax):
    """The native kernel at ``fn`` (``disk_query4`` or ``disk_query4_scan``) on one ray, with the tree record at
    ``walk_addr`` and the query buffer's record at ``io_addr`` (``ray`` [8]: its ray record): the number of hits
    (-1: refused for its stack), steps 2-5's answer in the buffer's ``result`` and ``total``.

    The raw call that :func:`query_ray` wraps. A loop over many rays (:func:`~.pixel_fold.query_rays`) calls it
    with the addresses and arrays taken out of ``bvh`` and the buffer once: taken out for every ray, they cost
    about 6 % of the query (their reference counts: README, Method M13, "ray loops without reference counts")."""
    return call_kernel(fn, walk_addr, ray_record(ray, ox, oy, oz, wx, wy, wz, tmin, tmax), io_addr)


@njit(cache=True, error_model="numpy", inline="always")
def query_ray(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, buf, counters, scan=False):
    """Steps 1-5 for one ray into the :class:`QueryBuffer` ``buf``: (hits, kept, lo, hi, total).

    As :func:`_select_surface`: the accepted surface is sorted positions
    lo..hi of buf.sd with normaliser ``total``, lo = hi = -1 if unsupported;
    ``counters`` [NUM_COUNTERS] gets the MERGED, SMALL_ACCEPTED and
    ZERO_WEIGHT surfaces added. If the hits overflow the buffer, only their
    number is defined (kept = 0, lo = hi = -1). The native kernel
    ``disk_query4`` answers when it is available (``disk_query4_scan`` with
    ``scan``: step 1 scans the leaf list :func:`leaf_list` put in ``buf`` for a box holding this ray's segment),
    else its twins
    :func:`~.bvh.collect_hits` (the native walk or the numba walk; the numba
    walk alone when the kernel refused the ray for its stack),
    :func:`~.surface_select._sorted_hits` and
    :func:`~.surface_select._select_surface`: the same bits.
    """
    walk = bvh.walk
    if has_native_query(bvh):
        fn = walk[WALK_SCAN_FN] if scan else walk[WALK_QUERY_FN]
        n_hits = native_query(fn, data_address(walk), buf.hits.ray, data_address(buf.io), ox, oy, oz, wx, wy, wz,
                              tmin, tmax)
        if n_hits >= 0:
            res = buf.result
            counters[MERGED] += res[RESULT_MERGED]
            counters[SMALL_ACCEPTED] += res[RESULT_SMALL_ACCEPTED]
            counters[ZERO_WEIGHT] += res[RESULT_ZERO_WEIGHT]
            if n_hits > buf.hits.slot.shape[0]:
                return n_hits, 0, -1, -1, 0.0
            return n_hits, res[RESULT_KEPT], res[RESULT_LO], res[RESULT_HI], buf.total[0]
        n_hits = collect_hits_binary(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, buf.hits)  # -1: its stack would overflow
    else:
        n_hits = collect_hits(bvh, ox, oy, oz, wx, wy, wz, tmin, tmax, buf.hits)
    if n_hits > buf.hits.slot.shape[0]:
        return n_hits, 0, -1, -1, 0.0
    nk = _sorted_hits(n_hits, bvh, buf)
    lo, hi, total = _select_surface(nk, buf.sd, buf.sback, ox, oy, oz, wx, wy, wz, buf.arcs, counters)
    return n_hits, nk, lo, hi, total


@njit(cache=True, error_model="numpy")
def batch_box(orig, dirs, band, order, i0, i1, box):
    """box [6] = (lo, hi) holding the segments x + t w, band[r, 0] <= t <= band[r, 1], of rays order[i0:i1], padded
    by :data:`LIST_PAD` of its coordinates' and the origins' size; False if a segment is not finite (an open band,
    "disks" mode), if an end's coordinates sum beyond the float range, or if the batch is empty, and then the box
    is not defined (the batch walks)."""
    if i1 <= i0:
        return False
    # the bounds in scalars, not in box: stores into box inside the loop could alias the rows it reads
    lx = ly = lz = np.inf
    hx = hy = hz = -np.inf
    size = 0.0
    for i in range(i0, i1):
        r = order[i]
        t0, t1 = band[r, 0], band[r, 1]
        x0, y0, z0 = orig[r, 0] + t0 * dirs[r, 0], orig[r, 1] + t0 * dirs[r, 1], orig[r, 2] + t0 * dirs[r, 2]
        x1, y1, z1 = orig[r, 0] + t1 * dirs[r, 0], orig[r, 1] + t1 * dirs[r, 1], orig[r, 2] + t1 * dirs[r, 2]
        # a NaN or infinite coordinate makes its end's sum non-finite (min and max would pass a NaN by); finite
        # coordinates whose sum overflows give False too, which costs only the list
        if not (math.isfinite(x0 + y0 + z0) and math.isfinite(x1 + y1 + z1)):
            return False
        lx, ly, lz = min(lx, min(x0, x1)), min(ly, min(y0, y1)), min(lz, min(z0, z1))
        hx, hy, hz = max(hx, max(x0, x1)), max(hy, max(y0, y1)), max(hz, max(z0, z1))
        size = max(size, abs(orig[r, 0]), abs(orig[r, 1]), abs(orig[r, 2]))
    size = max(size, abs(lx), abs(ly), abs(lz), abs(hx), abs(hy), abs(hz))
    pad = LIST_PAD * size + 1e-300  # (the tiny term keeps the pad positive where every coordinate is 0)
    box[0], box[1], box[2], box[3], box[4], box[5] = lx - pad, ly - pad, lz - pad, hx + pad, hy + pad, hz + pad
    return True


@njit(cache=True, inline="always")
def has_leaf_lists(bvh):
    """Can ``bvh`` answer a batch's rays through a leaf list? (The native kernels built, and its own record.)"""
    walk = bvh.walk
    return walk[WALK_LEAVES_FN] != 0 and walk[WALK_SCAN_FN] != 0 and record_matches(bvh)


@njit(cache=True, inline="always")
def leaf_list(bvh, buf):
    """Put in ``buf`` the list of leaves whose boxes overlap ``buf.box`` (native ``disk_leaves``); True if it
    holds them all, False if they exceed :data:`LIST_CAP` or the native kernels are off (then rays take the walk).

    Every leaf a ray's walk reaches is in the list when the box holds the ray's segment (:func:`batch_box`), and
    ``query_ray(..., scan=True)`` then gives the walk's answer bit for bit (README, Method M13, "leaf lists"); for a
    ray whose segment the list's box does not hold, or another tree, the kernel walks instead.
    """
    walk = bvh.walk
    if not has_leaf_lists(bvh):
        return False
    return call_kernel(walk[WALK_LEAVES_FN], data_address(walk), data_address(buf.box), data_address(buf.io)) >= 0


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
        buf = query_buffer(hit_cap)
        sd, sback, sid = buf.sd, buf.sback, buf.sid
        for r in range(c * CHUNK, min(n_rays, (c + 1) * CHUNK)):
            ox, oy, oz = orig[r, 0], orig[r, 1], orig[r, 2]
            wx, wy, wz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
            for q in range(NUM_COUNTERS):
                counters[r, q] = 0
            n_hits, nk, lo, hi, total = query_ray(bvh, ox, oy, oz, wx, wy, wz, band[r, 0], band[r, 1], buf, counters[r])
            counters[r, HITS] = n_hits  # on overflow, the retry sizes its buffers from this
            supported[r] = False
            if n_hits > hit_cap:
                out_cnt[r] = -1
                continue
            counters[r, CULLED] = n_hits - nk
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


def check_query_mode(mode: str) -> None:
    """ValueError unless ``mode`` is one of :data:`QUERY_MODES`."""
    if mode not in QUERY_MODES:
        raise ValueError(f"query mode {mode!r}: expected one of {QUERY_MODES}")


def depth_band(t_hit: np.ndarray | None, eps: float, n: int | None = None, mode: str = "scene") -> np.ndarray:
    """[R, 2] (t_min, t_max) of the disk hits a ray may use (README, Method M6.7).

    ``mode="disks"`` or ``t_hit=None``: (eps, inf), the faithful query of the
    disks alone. ``mode="scene"``: disks within
    [t (1 - s) - 10 eps, t (1 + s) + 10 eps] of the ray's own scene hit at
    distance ``t_hit`` [R] (s = :data:`BAND_SLACK`), so a ray takes the
    radiance of the surface it hits, not of disks behind that surface (where
    the surface has no disk) or of disks jutting out past a convex edge in
    front of it. Ray by ray as :func:`band_at`, which pass 2's trace kernel calls.
    """
    check_query_mode(mode)
    m = n if t_hit is None else len(t_hit)
    t = np.zeros(m) if t_hit is None else np.ascontiguousarray(t_hit, np.float64)
    band = np.empty((m, 2))
    _bands(t, float(eps), t_hit is not None and mode == "scene", band)
    return band


@njit(cache=True, inline="always")
def band_at(t, eps, scene_mode):
    """(t_min, t_max) of :func:`depth_band` for one ray with scene hit distance t (``scene_mode``: mode "scene").

    t_min = max(eps, t (1 - s) - 10 eps) as numpy's maximum takes it (a NaN stays NaN).
    """
    if not scene_mode:
        return eps, np.inf
    lo = t * (1 - BAND_SLACK) - 10 * eps
    return (lo if (lo > eps or lo != lo) else eps), t * (1 + BAND_SLACK) + 10 * eps


@njit(cache=True)
def _bands(t, eps, scene_mode, band):
    """band [R, 2] = :func:`band_at` of t [R]."""
    for r in range(t.shape[0]):
        band[r, 0], band[r, 1] = band_at(t[r], eps, scene_mode)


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
