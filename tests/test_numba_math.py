"""The bit-level helpers of reuse_torch.numba_math against the library calls they replace."""

import math

import numba
import numpy as np
import pytest

from reuse_torch.numba_math import bits_float, float32_ulp, float_bits


@numba.njit
def _cast_both(xs, bits, back):
    for i in range(xs.shape[0]):
        bits[i] = float_bits(xs[i])
        back[i] = bits_float(bits[i])


@numba.njit
def _ulps(xs, out):
    for i in range(xs.shape[0]):
        out[i] = float32_ulp(xs[i])


def _edge_values() -> np.ndarray:
    """Zeros, subnormals, the normal range's ends, powers of two and their neighbours, infinities, NaN."""
    tiny, huge = np.finfo(np.float64).tiny, np.finfo(np.float64).max
    pows = 2.0 ** np.arange(-1074, 1024, 1.0)
    return np.concatenate([[0.0, -0.0, 5e-324, tiny, np.nextafter(tiny, 0), huge, np.inf, -np.inf, np.nan],
                           pows, np.nextafter(pows, np.inf), np.nextafter(pows, 0)])


def _random_bit_patterns(n: int) -> np.ndarray:
    """Every exponent field equally likely, sign and mantissa random: subnormals, infinities and NaNs included."""
    rs = np.random.default_rng(7)
    bits = (rs.integers(0, 1 << 52, n, dtype=np.uint64) | (rs.integers(0, 2048, n, dtype=np.uint64) << np.uint64(52))
            | (rs.integers(0, 2, n, dtype=np.uint64) << np.uint64(63)))
    return bits.view(np.float64)


def test_bit_casts_are_numpy_views_and_invert_each_other():
    xs = np.concatenate([_edge_values(), _random_bit_patterns(10_000)])
    bits, back = np.empty(len(xs), np.uint64), np.empty(len(xs))
    _cast_both(xs, bits, back)
    assert np.array_equal(bits, xs.view(np.uint64))
    assert np.array_equal(back.view(np.uint64), xs.view(np.uint64))  # NaN payloads and -0.0 survive


@pytest.mark.parametrize("source", ["edges", "random"])
def test_float32_ulp_is_ldexp_of_frexp_bit_for_bit(source):
    xs = _edge_values() if source == "edges" else _random_bit_patterns(200_000)
    xs = np.abs(xs)  # offset_coord passes |p|
    out = np.empty(len(xs))
    _ulps(xs, out)
    want = np.array([math.ldexp(1.0, math.frexp(float(x))[1] - 24) if math.isfinite(x) else np.nan for x in xs])
    finite = np.isfinite(xs)
    assert np.array_equal(out[finite].view(np.uint64), want[finite].view(np.uint64))
    # Python's frexp refuses inf and NaN; C leaves frexp's exponent unspecified there, glibc's is 0, so the
    # kernel's libm branch gives 2^-24 (the same branch offset_coord took before float32_ulp)
    assert np.all(out[~finite] == 2.0**-24)
