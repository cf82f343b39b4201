"""Embree's C API inside numba kernels: one ray (or a packet of 8) per call, no Python between rays (README, Method M13).

embreex (:mod:`reuse_torch.tracer`) traces batches of numpy rays from Python.
A kernel that traces a whole path per thread needs Embree from compiled code,
so this module loads the same Embree 4 library embreex ships, builds the
scene through ctypes exactly as embreex does (flat triangle soup, 16-byte
vertex stride, ``RTC_SCENE_FLAG_ROBUST``, default build quality) and declares
``rtcIntersect1`` / ``rtcOccluded1`` and their 8-ray packet forms as external symbols numba links by name
(so kernels that call them stay cacheable). Rays are set up exactly as
embreex's ``run`` sets them (float32 origin and direction, tnear 0, tfar 1e37
or the shadow distance, mask ~0, NULL arguments), so the hits are the same.

RTCRayHit layout (Embree 4, ``rtcore_ray.h``; float32 / uint32 words, 16-byte aligned):
ray ``org[0:3] tnear dir[4:7] time tfar mask id flags`` (fields 0-11), hit
``Ng[12:15] u v primID geomID instID...`` (fields 12-19 and up), one word each
(``W_*`` name the fields read or set).

Packets of :data:`PACKET` = 8 rays (``rtcIntersect8`` / ``rtcOccluded8``) serve
rays traced together, as ILFR pass 2 traces 8 consecutive rays of a pixel
(README, Method M13, "rays in packets"). RTCRayHit8 is the same fields, each
an array of 8 lanes (structure of arrays, 32-byte aligned): field j of lane i
is word 8 j + i. Embree's packet traversal runs the same watertight triangle
test per lane as its single-ray one. Embree does not promise equal answers
(two faces at equal t could be reported in traversal order), but on every
ray measured a packet's hits were the single rays' bit for bit
(``tests/test_rtcore.py`` checks scattered and coherent rays).
"""

from __future__ import annotations

import ctypes
import glob
import os
import weakref

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types

RAYHIT_WORDS = 24  # RTCRayHit: 20 words (80 bytes), with room
PACKET = 8  # rays per packet
PACKET_FIELDS = 24  # RTCRayHit8: 12 ray fields, 8-9 hit fields (instPrimID by build), with room
PACKET_ALIGN = 32  # bytes (RTCRayHit8 and the valid mask)
W_TFAR, W_MASK, W_ID, W_FLAGS, W_U, W_V, W_PRIM, W_GEOM, W_INST = 8, 9, 10, 11, 15, 16, 17, 18, 19  # fields
INVALID_ID = 0xFFFFFFFF
TFAR_INFINITE = np.float32(1e37)  # embreex's tfar for closest-hit queries
RTC_SCENE_FLAG_ROBUST = 1 << 2
RTC_GEOMETRY_TYPE_TRIANGLE = 0
RTC_BUFFER_TYPE_INDEX, RTC_BUFFER_TYPE_VERTEX = 0, 1
RTC_FORMAT_UINT3, RTC_FORMAT_FLOAT3 = 0x5003, 0x9003


def _library_path() -> str:
    import embreex

    root = os.path.dirname(os.path.dirname(embreex.__file__))
    here = os.path.dirname(embreex.__file__)
    found = sorted(p for d in (os.path.join(root, "embreex.libs"), here, os.path.join(here, ".dylibs"))
                   for pattern in ("libembree4*.so*", "libembree4*.dylib") for p in glob.glob(os.path.join(d, pattern)))
    if not found:
        raise ImportError(f"no libembree4 shared library next to embreex ({root})")
    return found[0]


def _load() -> ctypes.CDLL:
    import embreex.rtcore  # noqa: F401  (loads the library and its TBB with the right search path)

    path = _library_path()
    lib = ctypes.CDLL(path)
    llvm.load_library_permanently(path)  # numba resolves rtcIntersect1 / rtcOccluded1 by name
    vp, u32 = ctypes.c_void_p, ctypes.c_uint
    for name, res, args in (
        ("rtcNewDevice", vp, [ctypes.c_char_p]), ("rtcReleaseDevice", None, [vp]),
        ("rtcNewScene", vp, [vp]), ("rtcSetSceneFlags", None, [vp, ctypes.c_int]),
        ("rtcCommitScene", None, [vp]), ("rtcReleaseScene", None, [vp]),
        ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
        ("rtcSetNewGeometryBuffer", vp, [vp, ctypes.c_int, u32, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t]),
        ("rtcCommitGeometry", None, [vp]), ("rtcAttachGeometry", u32, [vp, vp]), ("rtcReleaseGeometry", None, [vp]),
        ("rtcGetDeviceError", ctypes.c_int, [vp]),
    ):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


_LIB = _load()

# pointers travel as 64-bit integers (the same registers in the x86-64 and AArch64 C ABIs)
_intersect1 = types.ExternalFunction("rtcIntersect1", types.void(types.uint64, types.uint64, types.uint64))
_occluded1 = types.ExternalFunction("rtcOccluded1", types.void(types.uint64, types.uint64, types.uint64))
_packet_sig = types.void(types.uint64, types.uint64, types.uint64, types.uint64)  # (valid, scene, rayhit, args)
_intersect8 = types.ExternalFunction("rtcIntersect8", _packet_sig)
_occluded8 = types.ExternalFunction("rtcOccluded8", _packet_sig)


class RtcScene:
    """An Embree scene of the triangle soup ``vertices`` [F, 3, 3] (float64, rounded to float32 as embreex does).

    ``handle`` is the RTCScene pointer as an integer, the first argument of
    :func:`intersect1`, :func:`occluded1`, :func:`intersect8` and :func:`occluded8`. Freed with the object (keep it
    alive while a kernel uses its handle).
    """

    def __init__(self, vertices: np.ndarray):
        lib = _LIB
        tri = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3, 3)
        F = len(tri)
        self._device = lib.rtcNewDevice(None)
        if not self._device:
            raise RuntimeError("rtcNewDevice failed")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, RTC_SCENE_FLAG_ROBUST)
        geom = lib.rtcNewGeometry(self._device, RTC_GEOMETRY_TYPE_TRIANGLE)
        vb = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 16, 3 * F)
        ib = lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, F)
        if not vb or not ib:
            raise RuntimeError(f"Embree could not allocate buffers for {F} triangles (error {lib.rtcGetDeviceError(self._device)})")
        v = np.ctypeslib.as_array(ctypes.cast(vb, ctypes.POINTER(ctypes.c_float)), (3 * F, 4))
        v[:, :3] = tri.reshape(-1, 3).astype(np.float32)
        v[:, 3] = 0.0
        np.ctypeslib.as_array(ctypes.cast(ib, ctypes.POINTER(ctypes.c_uint)), (F, 3))[:] = \
            np.arange(3 * F, dtype=np.uint32).reshape(F, 3)
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self._scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._device)
        if err:
            raise RuntimeError(f"Embree scene build failed (error {err})")
        self.handle = np.uint64(self._scene)
        weakref.finalize(self, _release, lib, self._scene, self._device)  # also at interpreter exit, in order



def _release(lib: ctypes.CDLL, scene: int, device: int) -> None:
    lib.rtcReleaseScene(scene)
    lib.rtcReleaseDevice(device)


@numba.njit(cache=True)
def _aligned(n, dtype, align):
    """n elements of ``dtype`` starting at an ``align``-byte boundary (a view into a slightly larger array)."""
    raw = np.empty(n + align, dtype)  # align elements: room for any skip
    skip = ((align - raw.ctypes.data % align) % align) // raw.itemsize
    return raw[skip:skip + n]


@numba.njit(cache=True)
def new_rayhit() -> tuple:
    """A 16-byte aligned RTCRayHit buffer: (float32 words [>= 20], uint32 view, its address)."""
    f = _aligned(RAYHIT_WORDS, np.float32, 16)
    return f, f.view(np.uint32), np.uint64(f.ctypes.data)


@numba.njit(cache=True, inline="always")
def _put_ray(f, w, K, i, ox, oy, oz, dx, dy, dz, tfar):
    """Ray (o, d) with tfar (float32) into lane i of a buffer of K lanes (field j of lane i is word K j + i; K = 1:
    one RTCRayHit), set up as embreex sets its rays, with the hit's ids cleared."""
    f[i], f[K + i], f[2 * K + i], f[3 * K + i] = np.float32(ox), np.float32(oy), np.float32(oz), np.float32(0.0)
    f[4 * K + i], f[5 * K + i], f[6 * K + i], f[7 * K + i] = np.float32(dx), np.float32(dy), np.float32(dz), np.float32(0.0)
    f[W_TFAR * K + i] = tfar
    w[W_MASK * K + i], w[W_ID * K + i], w[W_FLAGS * K + i] = np.uint32(INVALID_ID), np.uint32(0), np.uint32(0)
    w[W_PRIM * K + i] = w[W_GEOM * K + i] = w[W_INST * K + i] = np.uint32(INVALID_ID)


@numba.njit(cache=True, inline="always")
def _hit_at(f, w, K, i):
    """Lane i's closest hit in a buffer of K lanes, after Embree traced it: (prim [-1: miss], t, u, v)."""
    t, u, v = np.float64(f[W_TFAR * K + i]), np.float64(f[W_U * K + i]), np.float64(f[W_V * K + i])
    if w[W_PRIM * K + i] == np.uint32(INVALID_ID):
        return -1, t, u, v
    return np.int64(w[W_PRIM * K + i]), t, u, v


@numba.njit(cache=True, inline="always")
def _occluded_at(f, K, i) -> bool:
    """Lane i's occlusion in a buffer of K lanes (Embree sets an occluded ray's tfar to -inf)."""
    return f[W_TFAR * K + i] < 0.0


@numba.njit(cache=True, inline="always")
def intersect1(scene, f, w, addr, ox, oy, oz, dx, dy, dz):
    """Closest hit of one ray (float64 in, rounded to float32): (prim [-1: miss], t, u, v) as embreex reports them."""
    _put_ray(f, w, 1, 0, ox, oy, oz, dx, dy, dz, TFAR_INFINITE)
    _intersect1(scene, addr, np.uint64(0))
    return _hit_at(f, w, 1, 0)


@numba.njit(cache=True, inline="always")
def occluded1(scene, f, w, addr, ox, oy, oz, dx, dy, dz, tmax) -> bool:
    """Whether anything is hit along (o, d) for 0 < t < tmax (float32 as embreex rounds them)."""
    _put_ray(f, w, 1, 0, ox, oy, oz, dx, dy, dz, np.float32(tmax))
    _occluded1(scene, addr, np.uint64(0))
    return _occluded_at(f, 1, 0)


@numba.njit(cache=True)
def new_packet() -> tuple:
    """An RTCRayHit8 buffer and its valid mask: (float32 words, uint32 view, address, valid int32 [8], its address).

    Lane i of field j is word ``PACKET * j + i``; valid[i] = -1 marks lane i
    traced, 0 left out (Embree reads and writes only the valid lanes).
    """
    f = _aligned(PACKET * PACKET_FIELDS, np.float32, PACKET_ALIGN)
    valid = _aligned(PACKET, np.int32, PACKET_ALIGN)
    valid[:] = 0
    return f, f.view(np.uint32), np.uint64(f.ctypes.data), valid, np.uint64(valid.ctypes.data)


@numba.njit(cache=True, inline="always")
def set_lane(f, w, valid, i, ox, oy, oz, dx, dy, dz, tfar):
    """Ray (o, d) with tfar (float32) into lane i of a packet, set as :func:`intersect1` sets a single ray; marks it valid."""
    _put_ray(f, w, PACKET, i, ox, oy, oz, dx, dy, dz, tfar)
    valid[i] = -1


@numba.njit(cache=True, inline="always")
def intersect8(scene, addr, valid_addr):
    """Closest hits of a packet's valid lanes (read them with :func:`lane_hit`)."""
    _intersect8(valid_addr, scene, addr, np.uint64(0))


@numba.njit(cache=True, inline="always")
def occluded8(scene, addr, valid_addr):
    """Occlusion of a packet's valid lanes (read them with :func:`lane_occluded`)."""
    _occluded8(valid_addr, scene, addr, np.uint64(0))


@numba.njit(cache=True, inline="always")
def lane_hit(f, w, i):
    """Lane i's closest hit after :func:`intersect8`: (prim [-1: miss], t, u, v), as :func:`intersect1` returns it."""
    return _hit_at(f, w, PACKET, i)


@numba.njit(cache=True, inline="always")
def lane_occluded(f, i) -> bool:
    """Lane i's answer after :func:`occluded8`, as :func:`occluded1` gives it."""
    return _occluded_at(f, PACKET, i)
