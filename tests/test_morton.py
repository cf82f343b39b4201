"""Morton order (reuse/morton.py): the bit spread, and the order's definition."""

from __future__ import annotations

import numpy as np

from reuse_torch.reuse.morton import _spread3, morton_order


def _spread3_by_bits(v: int) -> int:
    return sum(((v >> b) & 1) << (3 * b) for b in range(10))


def test_the_spread_puts_bit_b_at_bit_3b():
    assert [_spread3(v) for v in range(1024)] == [_spread3_by_bits(v) for v in range(1024)]


def test_morton_order_sorts_by_interleaved_cell_and_keeps_ties_in_order():
    rng = np.random.default_rng(0)
    pts = rng.random((3000, 3))
    pts[1000:1100] = pts[5]  # many points in one cell
    bits = 4
    order = morton_order(pts, bits)
    lo, hi = pts.min(0), pts.max(0)
    cell = np.clip(((pts - lo) / (hi - lo) * 2**bits).astype(int), 0, 2**bits - 1)
    key = sum(np.array([_spread3_by_bits(int(c)) for c in cell[:, a]]) << a for a in range(3))
    assert np.array_equal(order, np.argsort(key, kind="stable"))
