"""Counter-based random numbers: u = hash(key, sample index, dimension).

Every random number is a pure function of (seed, pass, sample index,
dimension), so an image never depends on how the work was split into chunks
or workers (README, Method M11). The hash is SplitMix64's finaliser
(Steele, Lea, Flood, "Fast splittable pseudorandom number generators",
OOPSLA 2014) applied twice; the key comes from numpy's SeedSequence, which
hashes (seed, pass tag) with a stable, documented algorithm.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)

# Pass tags: one independent stream family per pass of each method.
PASS_CAMERA = 0  # path tracer / reconstruction camera paths
PASS_INDIRECT = 1  # ILFR pass 1 (indirect light samples)
PASS_RECONSTRUCT = 2  # ILFR pass 2
PASS_GATHER = 3  # recursive filtering gather rays
PASS_AAF = 4
PASS_PHOTON = 5
PASS_STAGE2 = 6  # adaptive stage 2 indirect samples (round r: PASS_STAGE2 + 16 r)
PASS_HEURISTIC = 7  # adaptive stage-1 reconstruction (N_1 rays; round r: PASS_HEURISTIC + 16 r)


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def stream_key(seed: int, *tags: int) -> int:
    """A 64-bit key for the stream family (seed, tags...), stable across platforms."""
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    ss = np.random.SeedSequence(int(seed), spawn_key=tuple(int(t) for t in tags))
    return int(ss.generate_state(1, np.uint64)[0])


@numba.njit(cache=True, inline="always")
def _mix64(z: np.uint64) -> np.uint64:
    """SplitMix64 finaliser of one uint64 (the scalar :func:`_mix`)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def stream_base(key: np.uint64, index: np.int64) -> np.uint64:
    """base = mix(key ^ index * golden): the per-sample half of the hash (README, Method M11.2), for kernels."""
    return _mix64(key ^ (np.uint64(index) * np.uint64(0x9E3779B97F4A7C15)))


@numba.njit(cache=True, inline="always")
def uniform_at(base: np.uint64, dim: int) -> float:
    """u = 2^-53 (mix(base + (dim + 1) golden) >> 11) in [0, 1): dimension ``dim`` of a sample, for kernels."""
    z = _mix64(base + np.uint64(dim + 1) * np.uint64(0x9E3779B97F4A7C15))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, parallel=True, fastmath=False)
def _uniform_kernel(key: np.uint64, idx: np.ndarray, dim: int, out: np.ndarray) -> None:
    """out[r, j] = uniform_at(stream_base(key, idx[r]), dim + j)."""
    for r in numba.prange(idx.shape[0]):
        base = stream_base(key, idx[r])
        for j in range(out.shape[1]):
            out[r, j] = uniform_at(base, dim + j)


def uniform(key: int, index: torch.Tensor, dim: int, n: int = 1) -> torch.Tensor:
    """Uniform numbers in [0, 1): [R, n] float64 for sample ``index`` [R] and dimensions dim..dim+n-1.

    53 random bits per number; exactly reproducible for a given (key, index, dim).
    A fused numba kernel (8x faster than the equivalent numpy expression,
    :func:`uniform_reference`, which the tests check it against bit for bit).
    """
    idx = np.ascontiguousarray(index.detach().cpu().numpy().astype(np.int64))
    out = np.empty((len(idx), n), np.float64)
    _uniform_kernel(np.uint64(key), idx, int(dim), out)
    return torch.from_numpy(out)


def uniform_reference(key: int, index: torch.Tensor, dim: int, n: int = 1) -> torch.Tensor:
    """The same numbers as :func:`uniform`, by plain numpy (the specification)."""
    idx = index.detach().cpu().numpy().astype(np.uint64)
    with np.errstate(over="ignore"):
        base = _mix(np.uint64(key) ^ (idx * _GOLDEN))
        dims = (np.arange(dim, dim + n, dtype=np.uint64) + np.uint64(1)) * _GOLDEN
        bits = _mix(base[:, None] + dims[None, :])
    return torch.from_numpy((bits >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0))
