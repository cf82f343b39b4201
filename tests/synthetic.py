"""A synthetic Cornell-like scene in plain numpy: pass-1 samples and rays without Embree (tests, benchmarks).

A unit room [0, 1]^3, open at z = 0 toward a camera in front, with two
axis-aligned blocks; closest hits by slab tests. Gives the disk query and
the radii realistic inputs (walls, corners, occluders) at any size.
"""

from __future__ import annotations

import numpy as np
import torch

from reuse_torch.sampling import cosine_hemisphere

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
    """Cosine-weighted unit directions [R, 3] about unit normals [R, 3]: the library's
    :func:`reuse_torch.sampling.cosine_hemisphere` on numpy input (u1, u2 drawn in that order)."""
    u1, u2 = rng.random(len(normal)), rng.random(len(normal))
    return cosine_hemisphere(torch.from_numpy(np.stack([u1, u2], 1)), torch.from_numpy(normal)).numpy()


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
    """Pass-1 samples in the Cornell-like room (README, Method M6, pass 1, geometry only).

    Returns (centres h [M, 3], normals n [M, 3] facing o, origins o [M, 3]).
    """
    rng = np.random.default_rng(seed)
    o, n_o = cornell_like_points(num_disks, rng)
    w = cosine_directions(n_o, rng)
    t, n_h = _trace_cornell_like(o, w)
    return o + t[:, None] * w, n_h, o
