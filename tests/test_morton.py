"""Morton order (reuse/morton.py): the bit spread, and the order's definition."""

from __future__ import annotations

import numpy as np

from reuse_torch.reuse.morton import _spread3, code_order, morton_order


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


def test_code_order_is_the_stable_order_of_the_kept_codes():
    """The counting sort behind both orders: entries with a code >= 0 by code, ties in index order; -1 left out."""
    rng = np.random.default_rng(1)
    for bits in (1, 2, 5):
        code = rng.integers(-1, 2 ** (3 * bits), 5000).astype(np.int32)
        code[100:400] = code[7]  # a long tie
        kept = np.flatnonzero(code >= 0)
        assert np.array_equal(code_order(code, bits), kept[np.argsort(code[kept], kind="stable")])
    assert len(code_order(np.full(10, -1, np.int32), 5)) == 0 and len(code_order(np.zeros(0, np.int32), 5)) == 0
