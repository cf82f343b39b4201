"""Embree's C API inside numba kernels: one ray per call, no Python between rays (README, Method M13).

embreex (:mod:`reuse_torch.tracer`) traces batches of numpy rays from Python.
A kernel that traces a whole path per thread needs Embree from compiled code,
so this module loads the same Embree 4 library embreex ships, builds the
scene through ctypes exactly as embreex does (flat triangle soup, 16-byte
vertex stride, ``RTC_SCENE_FLAG_ROBUST``, default build quality) and declares
``rtcIntersect1`` / ``rtcOccluded1`` as external symbols numba links by name
(so kernels that call them stay cacheable). Rays are set up exactly as
embreex's ``run`` sets them (float32 origin and direction, tnear 0, tfar 1e37
or the shadow distance, mask ~0, NULL arguments), so the hits are the same.

RTCRayHit layout (Embree 4, ``rtcore_ray.h``; float32 / uint32 words, 16-byte aligned):
ray ``org[0:3] tnear dir[4:7] time tfar mask id flags`` (words 0-11), hit
``Ng[12:15] u v primID geomID instID...`` (words 12-19 and up).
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

RAYHIT_WORDS = 32  # 128 bytes: RTCRayHit (64-80 bytes) with room to align it to 16 bytes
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


class RtcScene:
    """An Embree scene of the triangle soup ``vertices`` [F, 3, 3] (float64, rounded to float32 as embreex does).

    ``handle`` is the RTCScene pointer as an integer, the first argument of
    :func:`intersect1` and :func:`occluded1`. Freed with the object (keep it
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
def new_rayhit() -> tuple:
    """A 16-byte aligned RTCRayHit buffer: (float32 words [>= 20], uint32 view, its address)."""
    raw = np.empty(RAYHIT_WORDS, np.float32)
    skip = ((16 - raw.ctypes.data % 16) % 16) // 4
    f = raw[skip:skip + 24]
    return f, f.view(np.uint32), np.uint64(f.ctypes.data)


@numba.njit(cache=True, inline="always")
def _set_ray(f, w, ox, oy, oz, dx, dy, dz, tfar):
    f[0], f[1], f[2], f[3] = np.float32(ox), np.float32(oy), np.float32(oz), np.float32(0.0)
    f[4], f[5], f[6], f[7] = np.float32(dx), np.float32(dy), np.float32(dz), np.float32(0.0)
    f[8] = tfar
    w[9], w[10], w[11] = np.uint32(INVALID_ID), np.uint32(0), np.uint32(0)


@numba.njit(cache=True, inline="always")
def intersect1(scene, f, w, addr, ox, oy, oz, dx, dy, dz):
    """Closest hit of one ray (float64 in, rounded to float32): (prim [-1: miss], t, u, v) as embreex reports them."""
    _set_ray(f, w, ox, oy, oz, dx, dy, dz, TFAR_INFINITE)
    w[17], w[18], w[19] = np.uint32(INVALID_ID), np.uint32(INVALID_ID), np.uint32(INVALID_ID)
    _intersect1(scene, addr, np.uint64(0))
    if w[17] == np.uint32(INVALID_ID):
        return -1, np.float64(f[8]), np.float64(f[15]), np.float64(f[16])
    return np.int64(w[17]), np.float64(f[8]), np.float64(f[15]), np.float64(f[16])


@numba.njit(cache=True, inline="always")
def occluded1(scene, f, w, addr, ox, oy, oz, dx, dy, dz, tmax) -> bool:
    """Whether anything is hit along (o, d) for 0 < t < tmax (float32 as embreex rounds them)."""
    _set_ray(f, w, ox, oy, oz, dx, dy, dz, np.float32(tmax))
    _occluded1(scene, addr, np.uint64(0))
    return f[8] < 0.0
