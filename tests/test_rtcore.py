"""Embree from numba kernels (rtcore), the kernels' random numbers and camera rays: equal to the
batched Python paths bit for bit, so the fused path tracer renders the images the earlier code did."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
import torch

from reuse_torch import rng, rtcore
from reuse_torch.integrators.path import path_radiance
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

from .test_tracer import random_scene


@numba.njit(parallel=True)
def _trace(scene, o, d, tmax, prim, t, uv, occluded):
    for r in numba.prange(o.shape[0]):
        f32, w32, addr = rtcore.new_rayhit()
        prim[r], t[r], uv[r, 0], uv[r, 1] = rtcore.intersect1(scene, f32, w32, addr, o[r, 0], o[r, 1], o[r, 2],
                                                              d[r, 0], d[r, 1], d[r, 2])
        occluded[r] = rtcore.occluded1(scene, f32, w32, addr, o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tmax[r])


@numba.njit
def _trace_packets(scene, o, d, tmax, lanes, prim, t, uv, occluded):
    """The rays in packets of ``lanes`` valid lanes (the others left out), closest hit then occlusion."""
    K = rtcore.PACKET
    f, w, addr, valid, valid_addr = rtcore.new_packet()
    for g0 in range(0, o.shape[0], lanes):
        for test in range(2):
            valid[:] = 0
            for i in range(min(lanes, o.shape[0] - g0)):
                r = g0 + i
                tfar = rtcore.TFAR_INFINITE if test == 0 else np.float32(tmax[r])
                rtcore.set_lane(f, w, valid, (i * 3) % K, o[r, 0], o[r, 1], o[r, 2], d[r, 0], d[r, 1], d[r, 2], tfar)
            if test == 0:
                rtcore.intersect8(scene, addr, valid_addr)
            else:
                rtcore.occluded8(scene, addr, valid_addr)
            for i in range(min(lanes, o.shape[0] - g0)):
                r, lane = g0 + i, (i * 3) % K
                if test == 0:
                    prim[r], t[r], uv[r, 0], uv[r, 1] = rtcore.lane_hit(f, w, lane)
                else:
                    occluded[r] = rtcore.lane_occluded(f, lane)


def _random_rays(scale, R=20003, seed=2, coherent=False):
    """R rays: origins uniform in [-2, 2]^3 and directions uniform (or, ``coherent``, one origin per 64 rays and
    directions within about 0.01 rad of one axis, as a pixel's camera rays), scaled; tmax uniform in [0, 3)."""
    rs = np.random.default_rng(seed)
    o = rs.uniform(-2, 2, (R, 3)) * scale
    d = rs.normal(size=(R, 3))
    if coherent:
        o = np.repeat(o[::64], 64, axis=0)[:R]
        d = np.repeat(d[::64], 64, axis=0)[:R] + 0.01 * rs.normal(size=(R, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o, d, rs.uniform(0, 3, R) * scale


def _kernel_hits(tracer, o, d, tmax, lanes=0):
    """(prim, t, uv, occluded) of the rays traced one by one (lanes = 0) or in packets of ``lanes`` valid lanes."""
    R = len(o)
    out = np.empty(R, np.int64), np.empty(R), np.empty((R, 2)), np.empty(R, np.bool_)
    if lanes:
        _trace_packets(tracer.rtc.handle, o, d, tmax, lanes, *out)
    else:
        _trace(tracer.rtc.handle, o, d, tmax, *out)
    return out


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_kernel_hits_equal_the_tracer(scale):
    scene = random_scene(5, scale=scale)
    tracer = Tracer(scene)
    o, d, tmax = _random_rays(scale)
    prim, t, uv, occ = _kernel_hits(tracer, o, d, tmax)
    h = tracer.intersect(torch.from_numpy(o), torch.from_numpy(d))
    assert 0.1 < h.mask.double().mean() < 0.95
    np.testing.assert_array_equal(prim, h.prim.numpy())
    hit = prim >= 0
    np.testing.assert_array_equal(t[hit], h.t.numpy()[hit])
    np.testing.assert_array_equal(uv[hit], h.bary.numpy()[hit])
    ref = tracer.occluded(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(tmax)).numpy()
    assert 0.1 < ref.mean() < 0.9
    np.testing.assert_array_equal(occ, ref)


@pytest.mark.parametrize("scale, lanes, coherent", [(1e-3, 8, False), (1.0, 8, False), (1e3, 8, False),
                                                     (1.0, 5, False), (1.0, 1, False), (1e-3, 8, True),
                                                     (1.0, 8, True), (1e3, 8, True), (1.0, 5, True)])
def test_packets_equal_single_rays(scale, lanes, coherent):
    """rtcIntersect8 / rtcOccluded8 (the pass-2 kernel's camera, shadow and reconstruction rays) gave the single
    rays' answers bit for bit, full packets and packets with lanes left out (the lanes placed out of order), on
    scattered rays and on bundles as coherent as a pixel's camera rays (where Embree traverses the packet as
    one). Embree does not promise it (two faces at equal t may be reported by traversal order); this measures it."""
    tracer = Tracer(random_scene(5, scale=scale))
    o, d, tmax = _random_rays(scale, coherent=coherent)
    one, packed = _kernel_hits(tracer, o, d, tmax), _kernel_hits(tracer, o, d, tmax, lanes)
    assert 0.1 < (one[0] >= 0).mean() < 0.95 and 0.1 < one[3].mean() < 0.9
    hit = one[0] >= 0
    for a, b in ((one[0], packed[0]), (one[1], packed[1]), (one[2][hit], packed[2][hit]), (one[3], packed[3])):
        np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))  # the same bits (u, v: of hits only)


def test_uniform_equals_the_numpy_specification():
    key = rng.stream_key(5, rng.PASS_CAMERA)
    idx = torch.arange(0, 10**6, 7, dtype=torch.int64) * 977
    assert torch.equal(rng.uniform(key, idx, 3, 6), rng.uniform_reference(key, idx, 3, 6))


def _torch_rays(cam, pixel, jitter):
    """The camera's rays as the earlier torch code computed them (the oracle of ray_direction)."""
    right, up, fwd = (torch.from_numpy(v) for v in cam.frame())
    x = (pixel % cam.width).to(torch.float64) + jitter[:, 0]
    y = (pixel // cam.width).to(torch.float64) + jitter[:, 1]
    tan_half = math.tan(math.radians(cam.fov_y_deg) / 2)
    sx = (2.0 * x / cam.width - 1.0) * tan_half * (cam.width / cam.height)
    sy = (1.0 - 2.0 * y / cam.height) * tan_half
    d = fwd[None] + sx[:, None] * right[None] + sy[:, None] * up[None]
    return d / torch.linalg.norm(d, dim=1, keepdim=True)


@pytest.mark.parametrize("name, w, h", [("cornell_box", 64, 64), ("staircase", 33, 17)])
def test_camera_rays_equal_the_torch_formula(name, w, h):
    cam = get_scene(name, w, h).camera
    pix = torch.arange(w * h).repeat_interleave(8)
    jitter = rng.uniform(rng.stream_key(1, 0), torch.arange(len(pix)), 0, 2)
    o, d = cam.generate_rays(pix, jitter)
    assert torch.equal(d, _torch_rays(cam, pix, jitter))
    assert torch.equal(o, torch.as_tensor(cam.origin, dtype=torch.float64).expand(len(pix), 3))


def test_given_first_hits_equal_traced_ones(cornell_small):
    """path_radiance from the caller's first hits (ILFR's way) equals tracing them in the kernel."""
    scene, tracer = cornell_small
    pix = torch.arange(scene.camera.num_pixels).repeat_interleave(2)
    sid = torch.arange(len(pix))
    key = rng.stream_key(3, 0)
    o, d = scene.camera.generate_rays(pix, rng.uniform(key, sid, 0, 2))
    a = path_radiance(scene, tracer, o, d, key, sid, dim0=2)
    b = path_radiance(scene, tracer, o, d, key, sid, dim0=2, first_hits=tracer.intersect(o, d))
    for k in ("emitted", "direct", "indirect"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k
    assert float(a.indirect.sum()) > 0
