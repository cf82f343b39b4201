"""ILFR pass 2's direct light: the path tracer's NEE + BSDF sampling with the power heuristic.

On a scene whose emitter touches walls (configs/scenes/contact_light.yaml: a
ceiling light flush against the back wall, a column beside it), light-only
NEE has unbounded variance: its value f Le cos_x cos_y / (p_A |x - y|^2)
blows up at the contacts. With MIS every sample is bounded: the NEE part is
rho Le cos_x p_l / (pi (p_l^2 + p_b^2)) <= rho Le / 2 (as p_l / (p_l^2 + p_b^2)
<= 1 / (2 p_b), p_b = cos_x / pi) and the BSDF part rho Le w_b <= rho Le.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reuse_torch import rng
from reuse_torch.integrators import ilfr, ilfr_pass2
from reuse_torch.integrators.path import path_radiance, render_path
from reuse_torch.reuse.disks import Disks
from reuse_torch.scene import get_scene
from reuse_torch.tracer import Tracer

SCENE = Path(__file__).resolve().parent.parent / "configs" / "scenes" / "contact_light.yaml"


@pytest.fixture(scope="module")
def contact():
    scene = get_scene(SCENE, 24, 24)
    return scene, Tracer(scene)


def test_every_direct_sample_is_bounded_where_light_only_nee_is_not(contact):
    scene, tracer = contact
    n, P = 64, scene.camera.num_pixels
    key = rng.stream_key(0, rng.PASS_RECONSTRUCT)
    block = ilfr_pass2._trace_block(scene, tracer, np.arange(P), n, key, ilfr_pass2._Clock())
    le, rho = scene.emission().numpy().max(0), scene.albedo().numpy().max(0)
    bound = le + 1.5 * rho * le  # emission seen at x, plus the NEE and BSDF parts (module docstring)
    assert (block.light <= bound).all() and block.light.max() > 0.5 * le.max()
    # the light-only estimator at the same camera rays and NEE samples breaks the bound at the contacts
    pix = np.repeat(np.arange(P), n)
    sid = torch.from_numpy(pix * n + np.tile(np.arange(n), P))
    o, d = scene.camera.rays_numpy(pix, rng.uniform(key, sid, 0, 2).numpy())
    L = path_radiance(scene, tracer, torch.from_numpy(o), torch.from_numpy(d), key, sid, dim0=2, max_depth=2,
                      estimator="light")
    assert ((L.emitted + L.direct).numpy() > bound).any(1).sum() >= 1


def test_no_direct_pixel_beyond_a_z_bound_of_the_path_tracer(contact):
    """Per pixel and channel, |ILFR direct - path-traced direct| / sigma < 6, sigma from the path tracer.

    The reference is the path tracer's direct light (max_depth = 2: emission
    seen plus light scattered once, NEE + MIS) at 512 spp; sigma^2 = s^2 / N
    + s^2 / 512 with s^2 its per-sample variance, the variance of ILFR's
    estimator too, since it is the same estimator. 6 sigma over 1728 values
    (Bonferroni) leaves room for the non-Gaussian tails of 64-sample means;
    a light-only outlier is tens of sigma away.
    """
    scene, tracer = contact
    ref_spp, n = 512, 64
    ref = render_path(scene, ref_spp, seed=5, max_depth=2, tracer=tracer)
    mean = ref.layers["direct"].numpy().reshape(-1, 3)
    s2 = ref.layers["variance"].numpy().reshape(-1, 3) * ref_spp
    samples = ilfr.sample_indirect(scene, tracer, np.full(scene.camera.num_pixels, 1), 1)
    rec = ilfr.reconstruct(scene, tracer, Disks.build(samples, scene.epsilon), n, seed=2)
    sigma = np.sqrt(s2 / n + s2 / ref_spp)
    dark = sigma == 0
    assert np.array_equal(rec.direct[dark], mean[dark])  # sky and black pixels: 0 in both
    z = np.abs(rec.direct - mean)[~dark] / sigma[~dark]
    assert z.max() < 6.0, z.max()
    # the image mean, a z-test at 4 sigma (independent pixels)
    z_mean = abs((rec.direct - mean).sum()) / np.sqrt((sigma**2).sum())
    assert z_mean < 4.0, z_mean
