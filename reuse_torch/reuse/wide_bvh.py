"""The 4-wide disk BVH: the binary BVH collapsed for the native AVX walk (README, Method M13).

The binary SAH tree of :mod:`.bvh` is collapsed top-down into nodes of up to
four children (Wald et al. 2008, "Getting rid of packets"; Embree's BVH4):
a wide node starts from a binary node's two children and repeatedly opens
the inner child of largest surface area until it holds four or only leaves.
Leaves are the binary leaves, the disks stay in the binary tree's slot order,
so a slot means the same disk in both walks.

Every box the wide walk tests is a binary node's box, and the slab test is
monotone in the box, so the wide walk reaches exactly the leaves the binary
walk reaches and both find the same hits (``tests/test_wide_bvh.py``).

Layout, packed in one uint8 buffer that the :class:`~.bvh.DiskBVH` keeps
alive (field ``wide``), with its record of pointers in field ``walk``
(indices WALK_* of ``native/disk_walk.c``):

- boxes [N4, 24] float64: per node lo x, lo y, lo z, hi x, hi y, hi z, four lanes each;
- child [N4, 4] int64: an inner child's wide node, or ~b for binary leaf b;
- nchild [N4] int64: children in use (lanes beyond are ignored);
- soa [8, M + SOA_PAD] float64: per slot centre x, y, z, normal x, y, z,
  R^2 (1 + 1e-9), R (structure of arrays for four- or eight-at-a-time loads; SOA_PAD slots of padding).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..native import kernel_address

WIDTH = 4
#: rows of the per-slot table (see the module docstring)
SOA_ROWS = 8
#: zero slots after the last disk in each row: a leaf's last group of eight (AVX-512) may read past it
SOA_PAD = 8
#: the tree record's fields, in native/disk_walk.c's order
(WALK_FN, WALK_BOXES, WALK_CHILD, WALK_NCHILD, WALK_START, WALK_COUNT, WALK_SOA, WALK_STRIDE, WALK_NODES,
 WALK_QUERY_FN, WALK_DISK_INDEX, WALK_LEAVES_FN, WALK_SCAN_FN) = range(13)
WALK_FIELDS = 13
#: the hit buffer's record (:func:`~.bvh.hit_buffer`): pointers to its arrays and their capacities
IO_SLOT, IO_T, IO_F, IO_DIST, IO_Z, IO_BACK, IO_CAP, IO_STACK, IO_STACK_CAP = range(9)
IO_FIELDS = 9
#: the query buffer's record (:func:`~.disk_query.query_buffer`): the hit buffer's, then the arrays of steps 2-5
IO_SD, IO_SBACK, IO_SID, IO_KZ, IO_KPOS, IO_ARCS, IO_CONST, IO_RESULT, IO_TOTAL = range(IO_FIELDS, IO_FIELDS + 9)
#: ... then the leaf list of a batch of rays (``disk_leaves``): its boxes, leaves, length, capacity, and the box and
#: tree it was made for
IO_LIST_BOX, IO_LIST_LEAF, IO_LIST_N, IO_LIST_CAP, IO_LIST_OF, IO_LIST_TREE = range(IO_FIELDS + 9, IO_FIELDS + 15)
IO_QUERY_FIELDS = IO_FIELDS + 15


@njit(cache=True, inline="always")
def _half_area(lo, hi, k):
    ex, ey, ez = hi[k, 0] - lo[k, 0], hi[k, 1] - lo[k, 1], hi[k, 2] - lo[k, 2]
    return ex * ey + ey * ez + ez * ex


@njit(cache=True)
def _collapse(node_lo, node_hi, left, right, boxes, child, nchild):
    """Fill boxes, child, nchild (rows >= the number of wide nodes) breadth first; return the number of wide nodes."""
    queue = np.empty(boxes.shape[0], np.int64)  # binary node of each wide node
    queue[0] = 0
    head, tail = 0, 1
    ch = np.empty(WIDTH, np.int64)
    while head < tail:
        k = queue[head]
        w = head
        head += 1
        if left[k] < 0:  # a root that is a leaf
            ch[0], nc = k, 1
        else:
            ch[0], ch[1], nc = left[k], right[k], 2
        while nc < WIDTH:
            best, best_area = -1, -1.0
            for i in range(nc):
                if left[ch[i]] >= 0:
                    a = _half_area(node_lo, node_hi, ch[i])
                    if a > best_area:
                        best, best_area = i, a
            if best < 0:
                break
            c = ch[best]
            for i in range(nc, best + 1, -1):
                ch[i] = ch[i - 1]
            ch[best], ch[best + 1] = left[c], right[c]
            nc += 1
        nchild[w] = nc
        for i in range(WIDTH):
            c = ch[i] if i < nc else -1
            for a in range(3):
                boxes[w, a * WIDTH + i] = node_lo[c, a] if c >= 0 else 0.0
                boxes[w, (3 + a) * WIDTH + i] = node_hi[c, a] if c >= 0 else 0.0
            if c < 0:
                child[w, i] = 0
            elif left[c] >= 0:
                queue[tail] = c
                child[w, i] = tail
                tail += 1
            else:
                child[w, i] = ~c
    return tail


def _views(buf: np.ndarray, n4: int, stride: int):
    """The boxes, child, nchild and soa arrays inside ``buf`` (byte offsets in that order)."""
    sizes = (n4 * 24 * 8, n4 * WIDTH * 8, n4 * 8, SOA_ROWS * stride * 8)
    offs = np.concatenate([[0], np.cumsum(sizes)])
    boxes = buf[offs[0]:offs[1]].view(np.float64).reshape(n4, 24)
    child = buf[offs[1]:offs[2]].view(np.int64).reshape(n4, WIDTH)
    nchild = buf[offs[2]:offs[3]].view(np.int64)
    soa = buf[offs[3]:offs[4]].view(np.float64).reshape(SOA_ROWS, stride)
    return boxes, child, nchild, soa


def widen(node_lo, node_hi, left, right, start, count, centres, normals, radii, disk_index,
          miss_d2_factor: float) -> tuple[np.ndarray, np.ndarray]:
    """The 4-wide tree of a binary disk BVH: (wide [bytes] uint8, walk [WALK_FIELDS] int64).

    ``walk[WALK_FN]`` is the native walk's address, ``walk[WALK_QUERY_FN]``
    that of the whole per-ray query (the walk, then query steps 2-5), ``walk[WALK_LEAVES_FN]`` and
    ``walk[WALK_SCAN_FN]`` those of a batch's leaf list and of the query that scans it, 0 when
    the native kernels are off or unavailable (the numba walk then runs); an empty BVH gets an
    all-zero record. The record's pointers refer to ``wide`` and to the
    binary tree's ``start``, ``count`` and ``disk_index``: valid while the DiskBVH holding all of them lives, which
    is why ``DiskBVH._replace`` rebuilds them and a query checks that the record points at its tree's own arrays.
    """
    walk = np.zeros(WALK_FIELDS, np.int64)
    m = radii.shape[0]
    if left.shape[0] == 0:
        return np.zeros(0, np.uint8), walk
    inner = max(1, int((left >= 0).sum()))
    stride = m + SOA_PAD
    scratch = (np.empty((inner, 24)), np.empty((inner, WIDTH), np.int64), np.empty(inner, np.int64))
    n4 = int(_collapse(node_lo, node_hi, left, right, *scratch))
    wide = np.empty(n4 * (24 + WIDTH + 1) * 8 + SOA_ROWS * stride * 8, np.uint8)
    boxes, child, nchild, soa = _views(wide, n4, stride)
    boxes[:], child[:], nchild[:] = scratch[0][:n4], scratch[1][:n4], scratch[2][:n4]
    soa[:, m:] = 0.0
    soa[0:3, :m] = centres.T
    soa[3:6, :m] = normals.T
    soa[6, :m] = radii * radii * miss_d2_factor  # bvh.collect_hits' pre-test bound, the same product
    soa[7, :m] = radii
    walk[WALK_FN] = kernel_address("disk_walk", "disk_walk4")
    if walk[WALK_FN]:
        walk[WALK_QUERY_FN] = kernel_address("disk_walk", "disk_query4")
        walk[WALK_LEAVES_FN] = kernel_address("disk_walk", "disk_leaves")
        walk[WALK_SCAN_FN] = kernel_address("disk_walk", "disk_query4_scan")
    walk[WALK_BOXES], walk[WALK_CHILD], walk[WALK_NCHILD] = boxes.ctypes.data, child.ctypes.data, nchild.ctypes.data
    walk[WALK_START], walk[WALK_COUNT] = start.ctypes.data, count.ctypes.data
    walk[WALK_SOA], walk[WALK_STRIDE], walk[WALK_NODES] = soa.ctypes.data, stride, n4
    walk[WALK_DISK_INDEX] = disk_index.ctypes.data
    return wide, walk
