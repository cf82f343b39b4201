"""Colour: the Rec. 709 luminance Y = 0.2126 R + 0.7152 G + 0.0722 B, defined once.

One function per array dialect, same weights: :func:`luminance` for numpy
and torch arrays here, :func:`reuse_torch.numba_math.luminance3` inside
numba kernels (it reads the same three constants).
"""

from __future__ import annotations

import numpy as np
import torch

#: Rec. 709 luminance weights of R, G, B
LUMA_R, LUMA_G, LUMA_B = 0.2126, 0.7152, 0.0722
LUMA = np.array([LUMA_R, LUMA_G, LUMA_B])


def luminance(rgb):
    """Y [...] of colours rgb [..., 3]: a numpy array (float64) for numpy input, a tensor of rgb's dtype for torch."""
    if isinstance(rgb, torch.Tensor):
        return (rgb * torch.tensor(LUMA, dtype=rgb.dtype)).sum(-1)
    return np.asarray(rgb, np.float64) @ LUMA
