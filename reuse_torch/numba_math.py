"""Scalar maths for numba kernels: luminance, orthonormal basis, cosine-weighted direction, float64 bits.

The numba dialect of routines that also exist for torch tensors
(:mod:`reuse_torch.sampling`, :mod:`reuse_torch.color`), with the same
arithmetic in the same order. Every function takes and returns plain floats
(tuples of them), is small enough for LLVM to inline, and is meant to be called per
ray inside a ``prange`` loop. :func:`float_bits`, :func:`bits_float` and
:func:`float32_ulp` read and build float64 numbers from their IEEE 754 bits,
for the ray offsets of :mod:`reuse_torch.shading`.
"""

from __future__ import annotations

import math

import numba
import numba.extending

from .color import LUMA_B, LUMA_G, LUMA_R


@numba.njit(cache=True)
def luminance3(r: float, g: float, b: float) -> float:
    """Y = 0.2126 r + 0.7152 g + 0.0722 b (Rec. 709, :mod:`reuse_torch.color`)."""
    return LUMA_R * r + LUMA_G * g + LUMA_B * b


@numba.njit(cache=True)
def onb(nx: float, ny: float, nz: float):
    """Tangents (t, b), each a 3-tuple, with (t, b, n) right-handed orthonormal about the unit vector n.

    Duff et al., "Building an orthonormal basis, revisited", JCGT 6(1), 2017.
    """
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx), (b, sign + ny * ny * a, -ny)


@numba.njit(cache=True)
def cosine_direction(u1: float, u2: float, nx: float, ny: float, nz: float):
    """Cosine-weighted direction about the unit normal n (Malley's method): (wx, wy, wz, cos_theta).

    u1, u2 uniform in [0, 1); pdf = cos_theta / pi. A uniform point on the
    unit disk (radius sqrt(u1), angle 2 pi u2) lifted to the hemisphere,
    rotated into the frame of :func:`onb`.
    """
    rad = math.sqrt(u1)
    phi = 2.0 * math.pi * u2
    lx, ly, lz = rad * math.cos(phi), rad * math.sin(phi), math.sqrt(max(0.0, 1.0 - u1))
    t, b = onb(nx, ny, nz)
    wx = lx * t[0] + ly * b[0] + lz * nx
    wy = lx * t[1] + ly * b[1] + lz * ny
    wz = lx * t[2] + ly * b[2] + lz * nz
    return wx, wy, wz, lz


@numba.extending.intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's ``llvm.fma``: exact on any CPU, a single instruction where it has FMA)."""
    sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


def _bit_cast(src: numba.types.Type, dst: numba.types.Type, doc: str):
    """An intrinsic that reinterprets a 64-bit ``src`` value's bits as ``dst`` (LLVM's bitcast: no conversion)."""

    @numba.extending.intrinsic
    def cast(typingctx, x):
        if not (isinstance(x, type(src)) and x.bitwidth == 64):
            return None

        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], context.get_value_type(dst))

        return dst(src), codegen

    cast.__doc__ = doc
    return cast


float_bits = _bit_cast(numba.types.float64, numba.types.uint64, "The IEEE 754 bits of the float64 x as a uint64.")
bits_float = _bit_cast(numba.types.uint64, numba.types.float64,
                       "The float64 whose IEEE 754 bits are the uint64 u (the inverse of float_bits).")

#: the exponent field of a float64, and 2^-23: 2^(E - 1023) 2^-23 = 2^(e - 24) for e = E - 1022
_EXPONENT_MASK = 0x7FF0000000000000
_TWO_POW_M23 = 2.0**-23


@numba.njit(cache=True, inline="always")
def float32_ulp(a: float) -> float:
    """2^(e - 24) where a = m 2^e, 0.5 <= m < 1: ``math.ldexp(1.0, math.frexp(a)[1] - 24)``, bit for bit.

    That is one ULP of a float32 number with a's exponent. For a normal a
    (exponent field E, 0 < E < 2047) e = E - 1022, so the result is the power
    of two that a's own exponent field encodes, 2^(E - 1023), times 2^-23: an
    exact product, since 2^(E - 1046) >= 2^-1045 is representable. A mask and
    a multiply, where the two libm calls took about 14 ns per coordinate
    (README, Method M13); zero, subnormal, infinite and NaN a still take
    them (tests/test_numba_math.py checks both branches against them).
    """
    bits = float_bits(a)
    exponent = (bits >> numba.uint64(52)) & numba.uint64(0x7FF)
    if exponent != numba.uint64(0) and exponent != numba.uint64(0x7FF):
        return bits_float(bits & numba.uint64(_EXPONENT_MASK)) * _TWO_POW_M23
    _, e = math.frexp(a)
    return math.ldexp(1.0, e - 24)


@numba.njit(cache=True)
def norm3(x: float, y: float, z: float) -> float:
    """|(x, y, z)| summed as torch's CPU ``linalg.norm`` sums a row of 3: sqrt(fma(z, z, fma(y, y, x x))).

    So that vectors normalised here equal torch-normalised ones bit for bit (the camera rays).
    """
    return math.sqrt(fma(z, z, fma(y, y, x * x)))
