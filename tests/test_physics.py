"""End-to-end physics of the reuse methods, tight enough to catch wrong reuse code (README, Method M12).

``scripts/check_mutants.py`` runs these tests (and the reuse unit tests)
against deliberately broken copies of the reuse code: psi inflated by 5%,
disk radii doubled after shrinking, K = 48 neighbours, untented weights;
``results/README.md`` lists which test kills each. The statistics are stated
with the test.
"""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch.integrators.adaptive import render_adaptive
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.integrators.path import render_path
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

from .conftest import furnace_scene

A, LE = 0.5, np.array([1.0, 0.5, 0.25])
#: indirect radiance in the furnace: L = Le / (1 - a), minus emission Le and one-bounce direct a Le
INDIRECT = LE * A * A / (1 - A)


def furnace_indirect(render) -> np.ndarray:
    return render.layers["indirect"].reshape(-1, 3).mean(0).numpy() / INDIRECT


@pytest.mark.parametrize("method", ["ilfr", "adaptive"])
def test_furnace_indirect_layer(method):
    """The indirect layer alone (not the whole image, where it is a quarter) equals a^2 Le / (1 - a).

    ILFR reconstructs a constant psi exactly, so the only error is psi's own
    Monte Carlo noise: at M_p = 16 on 16 x 16 pixels about 0.75% per seed, and
    0.55% for the mean of two seeds; 2% is 3.6 sigma, and a psi off by 5% is
    5.5 sigma beyond it.
    """
    scene = furnace_scene(A, tuple(LE))
    tracer = Tracer(scene)
    if method == "ilfr":
        ratios = [furnace_indirect(render_ilfr(scene, mp=16, n=16, seed=s, tracer=tracer)) for s in (0, 1)]
    else:
        ratios = [furnace_indirect(render_adaptive(scene, "covariance", seed=s, tracer=tracer, m1=4, n1=8, mbar2=12,
                                                   n2=16)) for s in (0, 1)]
    mean = np.mean(ratios, axis=0)
    assert np.allclose(mean, 1.0, atol=0.02), mean


@pytest.fixture(scope="module")
def cornell32():
    scene = get_scene("cornell_box", 32, 32)
    tracer = Tracer(scene)
    refs = np.stack([blocks(render_path(scene, spp=1024, seed=100 + s, tracer=tracer).layers["indirect"])
                     for s in range(4)])
    return scene, tracer, refs


def blocks(img, b: int = 8) -> np.ndarray:
    """[H, W, 3] -> [H/b, W/b] block means of the channel mean."""
    y = np.asarray(img, np.float64).mean(-1)
    h, w = y.shape
    return y.reshape(h // b, b, w // b, b).mean((1, 3))


def test_ilfr_blocks_agree_with_the_path_tracer(cornell32):
    """Per 8 x 8 block, ILFR's indirect light (M_p = 8, N = 128, 4 seeds) against the path tracer (4 x 1024 spp).

    z = (mean_ILFR - mean_path) / sqrt(se_ILFR^2 + se_path^2) per block (16 blocks).
    Measured with the scene-guided query (README, Method M6.7): chi^2/dof = 1.2,
    total 0.9945 +- 0.0026 (the faithful disks-only query: 5.5 and 0.9835); the
    broken copies of scripts/check_mutants.py are listed in results/README.md.
    Bounds: chi^2/dof < 4, the total within 2%.
    """
    scene, tracer, refs = cornell32
    runs = np.stack([blocks(render_ilfr(scene, mp=8, n=128, seed=s, tracer=tracer).layers["indirect"]) for s in range(4)])
    z = (runs.mean(0) - refs.mean(0)) / np.sqrt(runs.var(0, ddof=1) / 4 + refs.var(0, ddof=1) / 4)
    chi2 = float((z ** 2).mean())
    total = runs.mean() / refs.mean()
    assert chi2 < 4, f"chi^2/dof {chi2:.1f}; z per block:\n{np.round(z, 1)}"
    assert abs(total - 1) < 0.02, total
