"""ILFR pass 2, query steps 2-5 on the hits of one ray: sort, group into surfaces, select (numba).

The numba half of the disk query of :mod:`.disk_query` (README, Method M6,
steps 2-5; the spec choices are listed in that module's docstring).
``native/disk_walk.c`` holds the C twins of :func:`_sorted_hits` and
:func:`_select_surface`, which must stay operation for operation the same
(``tests/test_native_query.py``); these run where the native kernel does not.
"""

from __future__ import annotations

import math

from numba import njit

from ..numba_math import onb

#: conflict test tolerance, sin(2 deg) (step 3)
CONFLICT_EPS = math.sin(math.radians(2.0))
#: surfaces with fewer disks than this need the coverage test (step 4)
SMALL_SURFACE_LIMIT = 4
#: footprint shrink for 1, 2 and 3 disks (step 4)
HULL_SHRINK = (0.5, 0.6, 0.7)
_TWO_PI = 2.0 * math.pi

#: the per-ray counters, columns of the kernel's ``counters`` [R, NUM_COUNTERS]:
#: disks hit (step 1), near back faces dropped (step 2), small surfaces merged into
#: the next and small surfaces that covered the ray (step 4), surfaces skipped for
#: zero weight (step 5)
HITS, CULLED, MERGED, SMALL_ACCEPTED, ZERO_WEIGHT = range(5)
NUM_COUNTERS = 5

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
def _sorted_hits(n_hits, bvh, buf):
    """Step 2: drop near back faces, sort by (z, disk index), gather into buf.sd/sback/sid. Returns n kept.

    ``buf``: the ray's :class:`~.disk_query.QueryBuffer`, whose ``hits`` hold its n_hits
    step-1 hits in ``bvh``'s slots. Insertion sort on the keys themselves: a
    ray has a few dozen hits, and this is the fastest sort at that size.
    (``native/disk_walk.c``'s ``sorted_hits`` is its C twin: it ranks distinct
    depths by counting, which gives this order, and runs this sort where depths tie.)
    """
    hits, k_z, k_pos, sd, sback, sid = buf.hits, buf.k_z, buf.k_pos, buf.sd, buf.sback, buf.sid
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
