"""The photon map: emission from the area lights, tracing with Russian roulette, and the kNN estimate.

README, Method M9 (Jensen, "Realistic image synthesis using photon mapping",
2001, ch. 5-7). Photons leave the emitter triangles with power
Phi = pi A_e L_e (1 + two_sided_e) / n_e (n_e photons from triangle e, so the
powers of each triangle sum exactly to its emitted power), bounce at Lambertian
surfaces with survival probability q = min(1, max_c rho_c) and carry
Phi rho / q afterwards. From hit ``min_bounce`` on (1: the indirect map, the
direct light being NEE's) every hit on a non-black surface is stored.

The estimate at a point y with normal n_y uses the k nearest photons
(scipy's ``cKDTree``): r = distance to the k-th (or r_max when fewer than k lie
within r_max); the photons strictly inside r and not facing away
(n_q . n_y > -1/2) enter with a normalised kernel weight K(d; r), so

    E(y) ~ sum_q K(d_q; r) Phi_q,       L_pm(y) = rho_y / pi E(y)        (M9.2)

The k-th photon, which sets r, is left out: for a uniform density lambda
the k - 1 photons inside are uniform in the disk given r, and
E[(k - 1) / (pi r^2)] = lambda exactly (pi lambda r^2 ~ Gamma(k)), where
Jensen's k / (pi r^2) is k / (k - 1) too bright. The same holds for every
normalised kernel (its mean over the disk is 1 / (pi r^2)).

Random numbers (README, Method M11): tag ``PASS_PHOTON``, counter = photon
index; dimension 0 picks the emitter triangle (stratified over the photons:
photon q uses (q + u) / n on the cdf), 1-2 the point, 3-4 the direction,
5 the side of a two-sided emitter; bounce b uses 6 + 3b .. 8 + 3b
(direction 2, roulette 1).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import torch

from .. import rng
from ..sampling import cosine_hemisphere
from ..scene.scene import Scene
from ..tracer import Tracer

#: kernels of the radiance estimate: uniform over the disk, Jensen's cone (k = 1), Epanechnikov
Kernel = Literal["box", "cone", "epanechnikov"]
KERNELS: tuple[str, ...] = get_args(Kernel)
EMIT_DIMS = 6
DIMS_PER_BOUNCE = 3
MAX_BOUNCES = 1024  # safety cap; Russian roulette ends photon paths long before


@dataclass
class PhotonMap:
    """Stored photons: position [Q, 3], normal [Q, 3] (facing the side the photon arrived from), power [Q, 3].

    ``emitted`` photons were shot (their power sums to ``emitted_power`` [3]);
    ``segments`` rays were traced in all; ``time_s`` is the wall time of tracing.
    """

    position: np.ndarray
    normal: np.ndarray
    power: np.ndarray
    emitted: int
    emitted_power: np.ndarray
    segments: int
    time_s: float = 0.0
    _tree: object = None

    @property
    def num_photons(self) -> int:
        return len(self.position)

    def tree(self):
        """The scipy ``cKDTree`` over the photon positions (built once)."""
        from scipy.spatial import cKDTree

        if self._tree is None:
            self._tree = cKDTree(self.position)
        return self._tree


def emitted_power(scene: Scene) -> np.ndarray:
    """[3] total power the emitters send out: sum_e pi A_e L_e (1 + two_sided_e) (eq. M9.1, summed)."""
    em = scene.emitters()
    area = scene.areas()[em.index].numpy()
    sides = 1.0 + em.two_sided.numpy().astype(np.float64)
    return (math.pi * (area * sides)[:, None] * em.emission.numpy()).sum(0)


def emit(scene: Scene, tracer: Tracer, count: int, key: int):
    """Photons leaving the lights: (origin [n, 3] offset, direction [n, 3], power [n, 3], emitter [n] int64).

    Triangle e is picked by the power pmf of NEE, stratified over the ``count``
    photons; each of its n_e photons carries pi A_e L_e (1 + two_sided_e) / n_e.
    """
    em = scene.emitters()
    q = torch.arange(count, dtype=torch.int64)
    u = rng.uniform(key, q, 0, EMIT_DIMS).numpy()
    strat = (np.arange(count) + u[:, 0]) / count
    e = np.minimum(np.searchsorted(em.cdf.numpy(), strat, side="right"), len(em.index) - 1)
    tri = em.vertices.numpy()[e]
    su = np.sqrt(u[:, 1])
    b1, b2 = u[:, 2] * su, 1.0 - su
    pos = (1.0 - b1 - b2)[:, None] * tri[:, 0] + b1[:, None] * tri[:, 1] + b2[:, None] * tri[:, 2]
    two = em.two_sided.numpy()[e]
    side = np.where(two & (u[:, 5] < 0.5), -1.0, 1.0)
    n = em.normal.numpy()[e] * side[:, None]
    n_t = torch.from_numpy(n)
    d = cosine_hemisphere(torch.from_numpy(u[:, 3:5].copy()), n_t)
    n_e = np.bincount(e, minlength=len(em.index))
    area = scene.areas()[em.index].numpy()
    per = math.pi * (area * (1.0 + em.two_sided.numpy()))[:, None] * em.emission.numpy() / np.maximum(n_e, 1)[:, None]
    o = tracer.offset_origin(torch.from_numpy(pos), n_t, em.index.numpy()[e])
    return o, d, per[e], e


def trace_photons(scene: Scene, tracer: Tracer, count: int, seed: int, min_bounce: int = 1,
                  tag: int = rng.PASS_PHOTON) -> PhotonMap:
    """Shoot ``count`` photons and store their hits from hit ``min_bounce`` on (1: the indirect map).

    Hit b (0 = the first surface a photon reaches) is stored when b >= min_bounce
    and the surface is not black; then the photon survives with
    q = min(1, max_c rho_c) and goes on with power Phi rho / q in a cosine
    direction on the side it arrived from.
    """
    t0 = time.perf_counter()
    key = rng.stream_key(seed, tag)
    o, d, power, _ = emit(scene, tracer, count, key)
    total = power.sum(0) if count else np.zeros(3)
    live = torch.arange(count, dtype=torch.int64)
    albedo = scene.albedo().numpy()
    stored: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    segments = 0
    for b in range(MAX_BOUNCES):
        if len(live) == 0:
            break
        hits = tracer.intersect(o, d)
        segments += len(live)
        m = hits.mask.numpy()
        live, d, power = live[m], d[m], power[m]
        pos, fn = hits.position.numpy()[m], hits.normal.numpy()[m]
        rho = albedo[hits.prim.numpy()[m]]
        n = np.where(((fn * d.numpy()).sum(1) < 0)[:, None], fn, -fn)
        if b >= min_bounce:
            keep = rho.max(1) > 0
            stored.append((pos[keep], n[keep], power[keep]))
        u = rng.uniform(key, live, EMIT_DIMS + DIMS_PER_BOUNCE * b, DIMS_PER_BOUNCE).numpy()
        q = np.minimum(1.0, rho.max(1))
        ok = u[:, 2] < q
        live, n, pos, face = live[ok], n[ok], pos[ok], hits.prim.numpy()[m][ok]
        power = power[ok] * rho[ok] / q[ok, None]
        n_t = torch.from_numpy(n)
        d = cosine_hemisphere(torch.from_numpy(u[ok, :2].copy()), n_t)
        o = tracer.offset_origin(torch.from_numpy(pos), n_t, face)
    cat = [np.concatenate([s[i] for s in stored]) if stored else np.zeros((0, 3)) for i in range(3)]
    return PhotonMap(*cat, emitted=count, emitted_power=total, segments=segments,
                     time_s=time.perf_counter() - t0)


@dataclass
class PhotonWeights:
    """Per-point kernel weights K(d_q; r) in CSR form: row j is ``photon``, ``weight`` [ptr[j]:ptr[j+1]]
    (photon indices increasing in distance), ``radius`` [R] the r of each point (0: no estimate)."""

    ptr: np.ndarray
    photon: np.ndarray
    weight: np.ndarray
    radius: np.ndarray


def kernel_weight(d: np.ndarray, r: np.ndarray, kernel: str) -> np.ndarray:
    """Normalised kernel K(d; r) (integral 1 over the disk of radius r): d, r broadcastable arrays, d < r."""
    base = 1.0 / (math.pi * r * r)
    if kernel == "box":
        return np.broadcast_to(base, np.broadcast(d, r).shape).copy()
    if kernel == "cone":  # Jensen's cone filter with k = 1: (1 - d / r) / (1 - 2/3)
        return 3.0 * base * (1.0 - d / r)
    if kernel == "epanechnikov":
        return 2.0 * base * (1.0 - (d / r) ** 2)
    raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def estimate_weights(pmap: PhotonMap, points: np.ndarray, normals: np.ndarray, k: int,
                     r_max: float | None, kernel: str = "box", workers: int = -1) -> PhotonWeights:
    """The kNN weights of the photon estimate (M9.2) at ``points`` [R, 3] with normals ``normals`` [R, 3].

    r = distance to the k-th nearest photon, which is left out (see the module
    docstring); with fewer than k photons within ``r_max``, r = r_max and all
    of them count. Photons on a surface facing the other way (n_q . n_y <= -1/2,
    e.g. the back of a thin wall) get no weight but still count toward the k;
    photons on a perpendicular surface count, as in Jensen's sphere estimate:
    at a concave edge they make up for the part of the disk off the surface.
    """
    R = len(points)
    Q = pmap.num_photons
    if R == 0 or Q == 0:
        return PhotonWeights(np.zeros(R + 1, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(R))
    kk = min(k, Q)
    bound = np.inf if r_max is None else float(r_max)
    dist, idx = pmap.tree().query(points, k=kk, distance_upper_bound=bound, workers=workers)
    dist, idx = dist.reshape(R, kk), idx.reshape(R, kk)
    found = np.isfinite(dist)
    full = found[:, -1]
    radius = np.where(full, np.where(np.isfinite(dist[:, -1]), dist[:, -1], 0.0), bound if np.isfinite(bound) else 0.0)
    use = found.copy()
    use[full, -1] = False  # the k-th photon sets r and is left out
    safe = np.where(found, idx, 0)
    use &= np.einsum("rkc,rc->rk", pmap.normal[safe], normals) > -0.5
    use &= (dist < radius[:, None]) & (radius[:, None] > 0)
    rows, cols = np.nonzero(use)
    w = kernel_weight(dist[rows, cols], radius[rows], kernel)
    ptr = np.zeros(R + 1, np.int64)
    np.cumsum(use.sum(1), out=ptr[1:])
    return PhotonWeights(ptr, idx[rows, cols].astype(np.int64), w, radius)


def irradiance(pmap: PhotonMap, weights: PhotonWeights) -> np.ndarray:
    """E(y) [R, 3] = sum_q K(d_q; r) Phi_q per row of ``weights``."""
    R = len(weights.ptr) - 1
    rows = np.repeat(np.arange(R), np.diff(weights.ptr))
    contrib = weights.weight[:, None] * pmap.power[weights.photon]
    return np.stack([np.bincount(rows, contrib[:, c], minlength=R) for c in range(3)], 1)
