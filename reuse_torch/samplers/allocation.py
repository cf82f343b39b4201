"""Scores -> integer stage-2 sample counts with an exact budget (README, Method M7, allocation).

One routine shared by every sampler: integer counts whose sum is exactly
M_2, by a documented rounding rule (README, Method M5).
"""

from __future__ import annotations

import math

import numpy as np


def allocate(scores: np.ndarray, budget: int, cap: int | np.ndarray | None = None,
             floor: int | np.ndarray = 0, mask: np.ndarray | None = None) -> np.ndarray:
    """Split ``budget`` samples over pixels in proportion to ``scores``; [P] int64 summing exactly to ``budget``.

    Args:
        scores: [P] per-pixel scores (any real values; see step 1).
        budget: B >= 0, total samples to hand out.
        cap: None (no cap), or the most samples a pixel may get, an int or [P] ints.
        floor: k_min, the fewest samples every masked pixel gets, an int or [P] ints.
        mask: [P] bool, pixels that may get samples (default all); others get 0.

    Steps:
        1. Clean scores: NaN, +-Inf and negatives -> 0; outside ``mask`` -> 0;
           then divided by their maximum (the proportions do not change).
        2. Floor: every masked pixel first gets k_min; the rest B' = B - sum k_min
           is split by score, with per-pixel room cap - k_min.
        3. Real targets r_p = B' s_p / sum_q s_q, water-filled under the cap:
           pixels with r_p >= room_p are fixed at room_p and the budget left is
           redistributed proportionally over the others, until none exceeds.
           If every positive-score pixel is full (or all scores are 0), the
           rest is spread uniformly (same water-filling, equal weights) over
           the masked zero-score pixels.
        4. Rounding, largest remainder (Hamilton's method): k_p = floor(r_p),
           then the B' - sum k_p units left go one each to the pixels with
           the largest fractional parts r_p - k_p, ties to the lower pixel
           index. Since sum_p r_p = B', fewer units are left than pixels with
           a non-zero fraction, so |k_p - r_p| < 1, and a pixel at its cap
           (fraction 0) never gets one more.

    Sums are math.fsum (exact, so independent of pixel order): permuting the
    pixels permutes the counts, except among pixels whose real targets have
    equal fractional parts, where the extra units go to the lower indices.

    Raises:
        ValueError: non-integer or negative budget, bad shapes, floor/cap
            negative or cap < floor, or an infeasible budget
            (B < sum of floors or B > sum of caps over the mask).
    """
    s = np.asarray(scores, np.float64)
    if s.ndim != 1:
        raise ValueError(f"allocate: scores must be [P], got shape {s.shape}")
    P = s.shape[0]
    m = _mask(mask, P)
    B = _count(budget, "budget")
    lo = np.where(m, _per_pixel(floor, P, "floor"), 0)
    hi = np.where(m, _per_pixel(cap, P, "cap"), 0) if cap is not None else np.where(m, np.iinfo(np.int64).max, 0)
    if np.any(hi < lo):
        raise ValueError("allocate: cap < floor for some pixel")
    n_lo = int(lo.sum())
    if B < n_lo:
        raise ValueError(f"allocate: budget {B} < floor total {n_lo} over {int(m.sum())} masked pixels")
    if cap is not None and B > int(hi.sum()):
        raise ValueError(f"allocate: budget {B} > cap total {int(hi.sum())} over {int(m.sum())} masked pixels")
    if B > 0 and not m.any():
        raise ValueError(f"allocate: budget {B} but the mask selects no pixel")

    s = np.where(m & np.isfinite(s) & (s > 0), s, 0.0)
    if s.any():
        s = s / s.max()  # proportions unchanged; keeps the exact sums below from overflowing
    room = (hi - lo).astype(np.float64) if cap is not None else np.where(m, np.inf, 0.0)
    extra = B - n_lo
    r, left = water_fill(s, extra, room)
    if left > 0:
        uniform = (m & (s == 0)).astype(np.float64)
        r_u, left = water_fill(uniform, left, room)
        r = r + r_u
    if left > 0:
        raise RuntimeError(f"allocate: {left} samples could not be placed (internal error)")
    return lo + largest_remainder(r, extra, room)


def water_fill(weights: np.ndarray, budget: int, room: np.ndarray) -> tuple[np.ndarray, int]:
    """Real targets r [P] proportional to ``weights`` (> 0 participates), capped at ``room`` [P].

    Returns (r, left): r_p = room_p for the capped pixels, the others share
    budget - sum(capped room) in proportion to their weights; ``left`` is
    the budget nobody could take (every participant full). ``room`` holds
    integers or inf, so ``left`` is an exact integer.
    """
    r = np.zeros_like(weights)
    free = weights > 0
    left = int(budget)
    while left > 0 and free.any():
        w = weights[free]
        r[free] = left * (w / math.fsum(w.tolist()))
        over = free & (r >= room)
        if not over.any():
            return r, 0
        r[over] = room[over]
        free &= ~over
        left -= int(room[over].sum())
    return r, left


def largest_remainder(r: np.ndarray, total: int, room: np.ndarray) -> np.ndarray:
    """Round real targets r [P] (summing to ``total``) to ints summing exactly to ``total`` (Hamilton).

    k = floor(r); the units left go to the largest fractional parts among
    pixels below ``room``, ties to the lower index.
    """
    k = np.minimum(np.floor(r), room).astype(np.int64)
    rest = int(total) - int(k.sum())
    if rest < 0:
        raise RuntimeError(f"allocate: rounding overshot the budget by {-rest} (internal error)")
    if rest:
        idx = np.nonzero(k < room)[0]
        order = idx[np.lexsort((idx, -(r[idx] - k[idx])))]
        if len(order) < rest:
            raise RuntimeError("allocate: not enough room for the rounding remainder (internal error)")
        k[order[:rest]] += 1
    return k


def _count(v, name: str) -> int:
    if isinstance(v, (bool, np.bool_)) or not float(v).is_integer() or v < 0:
        raise ValueError(f"allocate: {name} must be a non-negative integer, got {v!r}")
    return int(v)


def _per_pixel(v, P: int, name: str) -> np.ndarray:
    """int or [P] of non-negative integers -> [P] int64."""
    a = np.asarray(v)
    if a.ndim not in (0, 1) or (a.ndim == 1 and a.shape[0] != P):
        raise ValueError(f"allocate: {name} must be an int or [P={P}] ints, got shape {a.shape}")
    if a.size and (not np.all(np.isfinite(a.astype(np.float64))) or np.any(a.astype(np.float64) % 1 != 0) or np.any(a < 0)):
        raise ValueError(f"allocate: {name} must hold non-negative integers")
    return np.broadcast_to(a.astype(np.int64), (P,))


def _mask(mask, P: int) -> np.ndarray:
    if mask is None:
        return np.ones(P, bool)
    m = np.asarray(mask)
    if m.shape != (P,) or m.dtype != bool:
        raise ValueError(f"allocate: mask must be [P={P}] bool, got {m.dtype} {m.shape}")
    return m
