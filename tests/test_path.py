"""Path tracer: analytic white furnace, estimator agreement, z-tests between seeds, determinism."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import torch

from reuse_torch.integrators.path import render_path
from reuse_torch.tracer import Tracer

from .conftest import furnace_scene


def image_mean_and_stderr(render) -> tuple[np.ndarray, np.ndarray]:
    """Mean radiance over the image [3] and its standard error from the per-pixel variance layer."""
    P = render.image.shape[0] * render.image.shape[1]
    mean = render.image.reshape(-1, 3).mean(0).numpy()
    se = np.sqrt(render.layers["variance"].reshape(-1, 3).sum(0).numpy()) / P
    return mean, se


@pytest.mark.parametrize("albedo", [0.3, 0.7])
@pytest.mark.parametrize("estimator", ["mis", "bsdf"])
def test_white_furnace(albedo, estimator):
    """Light-only NEE is left out here: in a closed box its variance is unbounded near the
    edges (G = cos cos / r^2 with uniform area sampling), so its sample mean is heavy-tailed."""
    le = np.array([1.0, 0.5, 0.25])
    scene = furnace_scene(albedo, tuple(le))
    r = render_path(scene, spp=32, seed=3, estimator=estimator)
    expected = le / (1.0 - albedo)
    mean, se = image_mean_and_stderr(r)
    assert np.all(np.abs(mean - expected) < 5 * se + 1e-12), (mean, expected, se)
    assert np.all(np.abs(mean - expected) / expected < 0.02)
    assert r.metadata["nonfinite_samples"] == 0
    # the direct/indirect split: emitted + once-scattered = Le (1 + a), the rest is Le a^2 / (1 - a)
    d = r.layers["direct"].reshape(-1, 3).mean(0).numpy()
    assert np.allclose(d, le * (1 + albedo), rtol=0.03)


def test_white_furnace_fails_when_energy_is_lost():
    """The furnace test must be able to fail: cap the depth and the mean drops below Le / (1 - a)."""
    le = np.array([1.0, 1.0, 1.0])
    scene = furnace_scene(0.7, tuple(le))
    r = render_path(scene, spp=16, seed=3, max_depth=3)
    mean, se = image_mean_and_stderr(r)
    assert np.all(mean < le / 0.3 - 10 * se)
    assert np.allclose(mean, le * (1 + 0.7 + 0.49), rtol=0.02)  # exactly three segments: Le (1 + a + a^2)


def test_estimators_agree_on_cornell_box(cornell_small):
    """NEE+MIS, light-only and BSDF-only are unbiased: they agree in expectation.

    Independent seeds per estimator, so the z-scores are honest. BSDF-only
    hits the small light rarely, so its per-pixel error is heavy-tailed at
    this spp; it is compared over 4x4 pixel blocks, where the tails average out.
    """
    scene, tracer = cornell_small
    results = {e: render_path(scene, spp=128, seed=11 + i, estimator=e, tracer=tracer)
               for i, e in enumerate(("mis", "light", "bsdf"))}
    m_ref, se_ref = image_mean_and_stderr(results["mis"])
    for e in ("light", "bsdf"):
        m, se = image_mean_and_stderr(results[e])
        assert np.all(np.abs(m - m_ref) < 4 * np.sqrt(se**2 + se_ref**2)), (e, m, m_ref)
    z = per_pixel_z(results["light"], results["mis"])
    assert abs(z.mean()) < 0.15 and np.mean(np.abs(z) > 4) < 0.01
    zb = block_z(results["bsdf"], results["mis"], 4)
    assert abs(zb.mean()) < 0.5 and np.mean(np.abs(zb) > 4) < 0.03


def block_z(a, b, k: int) -> np.ndarray:
    """z-scores of the difference of k x k block means."""
    def blocks(x):
        h, w, c = x.shape
        return x.reshape(h // k, k, w // k, k, c).sum((1, 3)) / k**2
    diff = blocks((a.image - b.image).numpy())
    var = blocks((a.layers["variance"] + b.layers["variance"]).numpy()) / k**2
    ok = var > 0
    return diff[ok] / np.sqrt(var[ok])


def per_pixel_z(a, b) -> np.ndarray:
    var = (a.layers["variance"] + b.layers["variance"]).numpy()
    diff = (a.image - b.image).numpy()
    ok = var > 0
    return diff[ok] / np.sqrt(var[ok])


def test_two_seeds_z_test(cornell_small):
    scene, tracer = cornell_small
    a = render_path(scene, spp=32, seed=1, tracer=tracer)
    b = render_path(scene, spp=32, seed=2, tracer=tracer)
    z = per_pixel_z(a, b)
    assert not torch.equal(a.image, b.image)
    assert abs(z.mean()) < 0.1
    assert 0.8 < z.std() < 1.25  # heavy tails of the light-hit pixels widen it slightly
    assert np.mean(np.abs(z) > 4) < 0.005


def test_seed_is_bit_identical_however_the_work_is_split(cornell_small):
    scene, tracer = cornell_small
    a = render_path(scene, spp=8, seed=5, tracer=tracer)
    threads = numba.get_num_threads()
    assert threads > 1
    try:  # the path kernel's threads take its blocks of paths from a shared counter
        numba.set_num_threads(1)
        b = render_path(scene, spp=8, seed=5, tracer=Tracer(scene, threads=1), rays_per_chunk=1000)
    finally:
        numba.set_num_threads(threads)
    c = render_path(scene, spp=8, seed=5, tracer=tracer, rays_per_chunk=1 << 20)
    for k in a.layers:
        assert torch.equal(a.layers[k], b.layers[k]), k
        assert torch.equal(a.layers[k], c.layers[k]), k


def test_nonfinite_samples_are_zeroed_and_counted(cornell_small, monkeypatch):
    import reuse_torch.integrators.path as path

    scene, tracer = cornell_small
    real = path.path_radiance

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        out.indirect[::97] = float("nan")
        return out

    monkeypatch.setattr(path, "path_radiance", poisoned)
    r = path.render_path(scene, spp=4, seed=0, tracer=tracer)
    assert r.metadata["nonfinite_samples"] == len(range(0, 24 * 24 * 4, 97))  # one chunk of 2304 paths
    assert all(torch.isfinite(v).all() for v in r.layers.values())


def test_indirect_room_is_lit_only_indirectly():
    """The built-in indirect_room's camera sees nothing its uplights light directly: the direct
    layer is exactly 0 while the indirect one lights (almost) every pixel."""
    from reuse_torch.scene import get_scene

    r = render_path(get_scene("indirect_room", 32, 32), spp=4, seed=0)
    assert float(r.layers["direct"].abs().max()) == 0.0
    assert float((r.layers["indirect"].sum(-1) > 0).double().mean()) > 0.95
