"""The film's sums (reuse_torch/film.py): sequential in the sample index, bit for bit."""

from __future__ import annotations

import numpy as np
import torch

from reuse_torch.film import sum_samples


def _torch_sequential(block: torch.Tensor) -> torch.Tensor:
    """The definition: a float64 accumulator from 0, plus sample 0, 1, ... of every pixel."""
    acc = torch.zeros(block.shape[0], block.shape[2], dtype=torch.float64)
    for s in range(block.shape[1]):
        acc += block[:, s]
    return acc


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and bool((a.view(torch.int64) == b.view(torch.int64)).all())


def test_sum_samples_adds_in_sample_order_bit_for_bit():
    rng = np.random.default_rng(3)
    # magnitudes over many decades, so that any other order of additions would round differently
    v = rng.normal(size=(257, 64, 3)) * 10.0 ** rng.integers(-8, 9, (257, 64, 3))
    v[0] = -0.0  # a pixel of negative zeros sums to +0.0, as from a zero accumulator
    v[1, 5, 1], v[2, 7, 2], v[3, 1, 0] = np.inf, np.nan, -np.inf
    for block in (torch.from_numpy(v), torch.from_numpy(v.astype(np.float32)),
                  torch.from_numpy(v)[:, ::3], torch.from_numpy(v).transpose(0, 1).contiguous().transpose(0, 1)):
        got, want = sum_samples(block), _torch_sequential(block)
        assert _same_bits(got, want)
    assert torch.equal(sum_samples(torch.zeros(0, 8, 3)), torch.zeros(0, 3, dtype=torch.float64))
    assert _same_bits(sum_samples(torch.zeros(4, 0, 3)), torch.zeros(4, 3, dtype=torch.float64))
