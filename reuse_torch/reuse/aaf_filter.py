"""The AAF filter: separable tap weights, random picks of cached samples, and the filter as reuse matrices.

README, Method M8, eqs. (M8.3)-(M8.7) (Mehta et al. 2013; the seed paper's
Sect. 4.5). The filter runs on the cached values psi in two normalised 1-D
passes, horizontal then vertical, each with its *centre* pixel's geometry
(position, normal, z_min, window radius R):

- :func:`tap_weights` [P, T] (T = 2 R_max + 1 offsets) for one axis;
- :func:`pick_table` [P, T]: which cached sample of the tap pixel the
  horizontal pass reads for (intermediate pixel, tap): one of the tap pixel's
  cached samples, uniformly, on its own counter-based stream;
- :func:`filter_separable`: the image, O(P R) (the fast path);
- :func:`filter_matrix`: the same weights composed into one
  :class:`~reuse_torch.reuse.matrices.ReuseMatrices` W [P, M],
  A_{p,k} = rho_p sum_m F_v[p,m] F_h[m,t] [pick(m,t) = k], O(P R^2), from which
  the shared code gives A psi, H, V and C;
- :func:`window_groups`: the (2R+1)^2 windows Omega(c) whose grouped rows give
  H_Omega, V_Omega, C_Omega (eqs. M8.8-M8.10, ``ReuseMatrices.grouped``).

Arrays are torch float64 / int64 here (dense image algebra, README Design),
the matrices numpy as everywhere in :mod:`reuse_torch.reuse`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from .. import rng
from ..color import LUMA
from .matrices import ReuseMatrices

#: the largest window radius (pixels); pick counters are laid out for it: c * TAP_STRIDE + (o + R_MAX)
R_MAX = 50
TAP_STRIDE = 2 * R_MAX + 1
#: taps whose normal differs from the centre's by this angle or more are rejected (radians)
MAX_ANGLE = math.radians(5.0)
#: a pass keeps its input where the weights sum to this or less (M8.6)
WEIGHT_FLOOR = 1e-4


@dataclass(frozen=True)
class FilterGeometry:
    """What the filter reads per pixel (torch, [P, ...] row-major): the pass-1 G-buffer and the window.

    position [P, 3], normal [P, 3] (unit), hit [P] bool (a primary hit that
    needs indirect light), z_min [P] (> 0 where hit), radius [P] int64 in
    [0, R_MAX]; ``mu`` and ``O`` the bandlimit constants of (M8.5).
    """

    width: int
    height: int
    position: torch.Tensor
    normal: torch.Tensor
    hit: torch.Tensor
    z_min: torch.Tensor
    radius: torch.Tensor
    mu: float
    O: float

    @property
    def num_pixels(self) -> int:
        return self.width * self.height

    @property
    def r_max(self) -> int:
        return int(self.radius.max()) if self.num_pixels else 0


def neighbour(width: int, height: int, axis: int, offset: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(index [P] int64, inside [P] bool) of pixel p + offset along ``axis`` (0: x, 1: y), clamped where outside."""
    p = torch.arange(width * height)
    x, y = p % width, p // width
    if axis == 0:
        q, inside = x + offset, (x + offset >= 0) & (x + offset < width)
        return y * width + q.clamp(0, width - 1), inside
    q, inside = y + offset, (y + offset >= 0) & (y + offset < height)
    return q.clamp(0, height - 1) * width + x, inside


def tap_weights(g: FilterGeometry, axis: int) -> torch.Tensor:
    """[P, T] normalised 1-D weights of the pass along ``axis``, offsets -R_max..R_max (M8.4-M8.6).

    Tap t of centre c is rejected if outside the image or c's radius, if
    either has no hit, if angle(n_c, n_t) >= 5 deg, or if |p_c - p_t| >= z_min(c);
    otherwise g = exp(-2 s) for s = mu^2 O'^2 r_perp^2 <= 2, with
    O' = O (1 + 50 angle) / z_min(c). A centre whose weights sum to <= 1e-4
    keeps its input (weight 1 on itself). One numba kernel over the pixels
    (a stencil: 30x faster than the same arithmetic as whole-image torch ops on 2 busy cores).
    """
    R = g.r_max
    out = np.zeros((g.num_pixels, 2 * R + 1))
    f64 = lambda a: np.ascontiguousarray(a.numpy(), np.float64)  # noqa: E731
    _tap_kernel(g.width, g.height, axis, R, f64(g.position), f64(g.normal), np.ascontiguousarray(g.hit.numpy()),
                f64(g.z_min), np.ascontiguousarray(g.radius.numpy(), np.int64), float(g.mu), float(g.O),
                MAX_ANGLE, WEIGHT_FLOOR, out)
    return torch.from_numpy(out)


@numba.njit(cache=True, parallel=True)
def _tap_kernel(width, height, axis, R, pos, nrm, hit, zmin, radius, mu, O, max_angle, floor, out):
    """out[c, i]: the weight of tap offset i - R of centre c (see :func:`tap_weights`)."""
    for c in numba.prange(width * height):
        x, y = c % width, c // width
        total = 0.0
        if hit[c]:
            z = zmin[c]
            for i in range(2 * R + 1):
                o = i - R
                xx, yy = (x + o, y) if axis == 0 else (x, y + o)
                if abs(o) > radius[c] or xx < 0 or xx >= width or yy < 0 or yy >= height:
                    continue
                t = yy * width + xx
                if not hit[t]:
                    continue
                dot = nrm[c, 0] * nrm[t, 0] + nrm[c, 1] * nrm[t, 1] + nrm[c, 2] * nrm[t, 2]
                angle = math.acos(min(1.0, max(-1.0, dot)))
                d0, d1, d2 = pos[t, 0] - pos[c, 0], pos[t, 1] - pos[c, 1], pos[t, 2] - pos[c, 2]
                dist2 = d0 * d0 + d1 * d1 + d2 * d2
                if angle >= max_angle or dist2 >= z * z:
                    continue
                along = d0 * nrm[c, 0] + d1 * nrm[c, 1] + d2 * nrm[c, 2]
                op = O * (1.0 + 50.0 * angle) / z
                s = mu * mu * op * op * max(dist2 - along * along, 0.0)
                if s <= 2.0:
                    out[c, i] = math.exp(-2.0 * s)
                    total += out[c, i]
        if total > floor:
            for i in range(2 * R + 1):
                out[c, i] /= total
        else:
            for i in range(2 * R + 1):
                out[c, i] = 0.0
            out[c, R] = 1.0


def samples_by_pixel(pixel: np.ndarray, num_pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """(ptr [P + 1], order [M]): the cached samples of pixel t are order[ptr[t]:ptr[t+1]], in index order."""
    order = np.argsort(pixel, kind="stable")
    ptr = np.zeros(num_pixels + 1, np.int64)
    np.cumsum(np.bincount(pixel, minlength=num_pixels), out=ptr[1:])
    return ptr, order


def pick_table(pixel: np.ndarray, width: int, height: int, r_max: int, key: int) -> torch.Tensor:
    """[P, T] int64: the cached sample the horizontal pass reads for (intermediate pixel m, tap offset o); -1: none.

    pixel [M] is each cached sample's pixel. Tap t = m + o picks its j-th
    sample, j = floor(u (M_t)), with u on stream ``key`` at counter
    m * TAP_STRIDE + (o + R_MAX) (README, Method M8): independent across
    (pixel, tap) pairs, the same for any chunking, and a function of (m, t)
    only, so it does not depend on the window radius of the render.
    """
    if r_max > R_MAX:
        raise ValueError(f"window radius {r_max} exceeds R_MAX = {R_MAX}")
    P, T = width * height, 2 * r_max + 1
    ptr, order = samples_by_pixel(np.asarray(pixel, np.int64), P)
    count = np.diff(ptr)
    m = np.arange(P)[:, None]
    o = np.arange(-r_max, r_max + 1)[None, :]
    x = m % width + o
    inside = (x >= 0) & (x < width)
    t = np.where(inside, m + o, 0)
    u = rng.uniform(key, torch.from_numpy((m * TAP_STRIDE + (o + R_MAX)).reshape(-1)), 0, 1).numpy().reshape(P, T)
    j = np.minimum(np.floor(u * count[t]).astype(np.int64), np.maximum(count[t] - 1, 0))
    k = order[np.minimum(ptr[t] + j, max(len(order) - 1, 0))] if len(order) else np.zeros_like(t)
    return torch.from_numpy(np.where(inside & (count[t] > 0), k, -1))


def filter_separable(psi: torch.Tensor, gh: torch.Tensor, gv: torch.Tensor, picks: torch.Tensor,
                     width: int) -> torch.Tensor:
    """Filtered values [P, 3]: h_m = sum_o gh[m, o] psi[pick(m, o)], then out_p = sum_o gv[p, o] h[p + o W].

    psi [M, 3]; gh [P, Th], gv [P, Tv] from :func:`tap_weights`; picks
    [P, Th] from :func:`pick_table` (-1 reads 0). O(P (Th + Tv)).
    """
    P = gh.shape[0]
    psi = np.ascontiguousarray(torch.as_tensor(psi, dtype=torch.float64).numpy())
    h, out = np.zeros((P, 3)), np.zeros((P, 3))
    _filter_kernel(np.ascontiguousarray(gh.numpy()), np.ascontiguousarray(gv.numpy()),
                   np.ascontiguousarray(picks.numpy(), np.int64), psi, width, h, out)
    return torch.from_numpy(out)


@numba.njit(cache=True, parallel=True)
def _filter_kernel(gh, gv, picks, psi, width, h, out):
    """h_m = sum_i gh[m, i] psi[picks[m, i]]; out_p = sum_i gv[p, i] h[p + (i - R_v) width] (in order of i)."""
    P = gh.shape[0]
    for m in numba.prange(P):
        for i in range(gh.shape[1]):
            k = picks[m, i]
            if k >= 0 and gh[m, i] != 0.0:
                for c in range(3):
                    h[m, c] += gh[m, i] * psi[k, c]
    rv = (gv.shape[1] - 1) // 2
    height = P // width
    for p in numba.prange(P):
        y = p // width
        for i in range(gv.shape[1]):
            yy = y + i - rv
            if 0 <= yy < height and gv[p, i] != 0.0:
                for c in range(3):
                    out[p, c] += gv[p, i] * h[p + (i - rv) * width, c]


def filter_matrix(rho: torch.Tensor, gh: torch.Tensor, gv: torch.Tensor, picks: torch.Tensor, width: int,
                  num_samples: int, rows_per_chunk: int = 4096) -> ReuseMatrices:
    """The filter as reuse matrices W [P, M] (N = 1 per pixel): A_{p,k} = rho_p sum_m gv[p,m] gh[m,t] [pick(m,t)=k].

    rho [P, 3]; one "ray" per pixel, so B = A^2, B_lum = Y(A)^2 and N_s = 1.
    Entries of a row are sorted by k and summed in a fixed order
    (``torch.Tensor.coalesce``); rows are built ``rows_per_chunk`` at a time.
    ``W.apply(psi)`` equals ``rho * filter_separable(psi, ...)`` up to rounding.
    """
    P, Tv = gv.shape
    height = P // width
    rv = (Tv - 1) // 2
    m_of = torch.stack([neighbour(width, height, 1, i - rv)[0] for i in range(Tv)], 1)  # [P, Tv]
    parts = []
    for p0 in range(0, P, rows_per_chunk):
        p1 = min(P, p0 + rows_per_chunk)
        m = m_of[p0:p1]
        w = gv[p0:p1, :, None] * gh[m]  # [B, Tv, Th]
        k = picks[m]
        ok = (w > 0) & (k >= 0)
        row = torch.arange(p1 - p0)[:, None, None].expand_as(k)[ok]
        coo = torch.sparse_coo_tensor(torch.stack([row, k[ok]]), w[ok], (p1 - p0, max(num_samples, 1)),
                                      check_invariants=False).coalesce()
        r, col = coo.indices()
        f = coo.values()
        a = (rho[p0:p1][r] * f[:, None]).numpy()
        length = np.bincount(r.numpy(), minlength=p1 - p0).astype(np.int64)
        start = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
        parts.append(ReuseMatrices(num_samples, start, length, col.numpy().astype(np.int64), a, a**2, (a @ LUMA) ** 2,
                                   np.ones(p1 - p0)))
    return ReuseMatrices.concat(parts, num_samples)


def window_groups(width: int, height: int, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """The (2R+1)^2 window Omega(c) of every pixel c, clipped to the image: (ptr [P + 1], members), row-major."""
    p = np.arange(width * height)
    x, y = p % width, p // width
    x0, x1 = np.maximum(x - radius, 0), np.minimum(x + radius, width - 1)
    y0, y1 = np.maximum(y - radius, 0), np.minimum(y + radius, height - 1)
    sizes = (x1 - x0 + 1) * (y1 - y0 + 1)
    ptr = np.zeros(len(p) + 1, np.int64)
    np.cumsum(sizes, out=ptr[1:])
    g = np.repeat(p, sizes)
    local = np.arange(ptr[-1]) - ptr[:-1][g]
    wx = (x1 - x0 + 1)[g]
    members = (y0[g] + local // wx) * width + x0[g] + local % wx
    return ptr, members.astype(np.int64)
