"""The two-stage adaptive scheme: allocation follows H_p, budgets are exact, work is skipped when not needed."""

from __future__ import annotations

import numpy as np
import pytest

from reuse_torch.integrators.adaptive import render_adaptive, run_stage1, run_stage2, second_hit_distances
from reuse_torch.integrators.ilfr import render_ilfr
from reuse_torch.samplers import Sampler, get_sampler, register_sampler, requirements
from reuse_torch.scene import builtin_scene
from reuse_torch.tracer import Tracer


@pytest.fixture(scope="module")
def cornell32():
    scene = builtin_scene("cornell_box", 32, 32)
    return scene, Tracer(scene)


def proximity(scene, tracer, rays: int = 64, radius: float = 0.1) -> np.ndarray:
    """[P] fraction of cosine rays from each pixel's centre hit that meet a surface within
    ``radius`` x scene diagonal: near 0.5 in concave corners and contact regions, 0 on open walls."""
    import torch

    from reuse_torch.sampling import cosine_hemisphere

    cam = scene.camera
    pix = torch.arange(cam.num_pixels)
    o, d = cam.generate_rays(pix, torch.full((cam.num_pixels, 2), 0.5, dtype=torch.float64))
    h = tracer.intersect(o, d)
    n = torch.where(((h.normal * d).sum(1) < 0)[:, None], h.normal, -h.normal)
    rs = np.random.default_rng(0)
    u = torch.from_numpy(rs.uniform(size=(cam.num_pixels * rays, 2)))
    nn = n.repeat_interleave(rays, 0)
    w = cosine_hemisphere(u, nn)
    o = tracer.offset_origin(h.position.repeat_interleave(rays, 0), nn, h.prim.repeat_interleave(rays, 0))
    h2 = tracer.intersect(o, w)
    near = (h2.t < radius * scene.diagonal).reshape(-1, rays).to(torch.float64).mean(1)
    return torch.where(h.mask, near, 0.0).numpy()


def test_covariance_sampler_puts_samples_in_corners_and_contacts(cornell32):
    scene, tracer = cornell32
    st1 = run_stage1(scene, tracer, requirements([get_sampler("covariance")]), seed=4, m1=1, n1=16)
    r = run_stage2(scene, tracer, st1, "covariance", seed=4, mbar2=3, n2=16)
    alloc = r.layers["allocation"].numpy().ravel() - st1.counts  # the stage-2 samples
    prox = proximity(scene, tracer)
    m = st1.mask
    corners, open_walls = m & (prox > 0.15), m & (prox < 0.02)
    assert corners.sum() > 20 and open_walls.sum() > 20
    assert alloc[corners].mean() > 2 * alloc[open_walls].mean()


@pytest.mark.parametrize("pool", [True, False])
def test_budget_is_exact_and_samples_are_counted(cornell32, pool):
    scene, tracer = cornell32
    st1 = run_stage1(scene, tracer, set(), seed=1, m1=2)
    r = run_stage2(scene, tracer, st1, "uniform", seed=1, mbar2=2.5, n2=8, pool=pool, rounds=2)
    P_mask = int(st1.mask.sum())
    budget = int(round(2.5 * P_mask))
    assert r.metadata["samples_spent"] == 2 * P_mask + budget
    assert r.metadata["samples_used"] == (2 * P_mask if pool else 0) + budget
    assert r.layers["allocation"].numpy().ravel()[~st1.mask].sum() == 0


def test_uniform_sampler_needs_no_heuristic_pass(cornell32, monkeypatch):
    import reuse_torch.integrators.adaptive as adaptive

    scene, tracer = cornell32
    calls = []
    real = adaptive.reconstruct
    monkeypatch.setattr(adaptive, "reconstruct", lambda *a, **k: calls.append(a[3]) or real(*a, **k))
    render_adaptive(scene, "uniform", seed=0, mbar2=1, n2=8, tracer=tracer)
    assert calls == [8]  # the final reconstruction only, no N_1 pass
    calls.clear()
    render_adaptive(scene, "covariance", seed=0, mbar2=1, n1=16, n2=8, tracer=tracer)
    assert calls == [16, 8]


def test_uniform_adaptive_equals_uniform_ilfr_in_distribution(cornell32):
    """uniform with M_1 = 1 pooled + Mbar_2 = 3 is uniform ILFR at M_p = 4 (independent streams), over 4 seeds each:
    the mean indirect level agrees by a z-test (|z| < 3) and the per-pixel variance over seeds within 25%."""
    scene, tracer = cornell32
    a = [render_adaptive(scene, "uniform", seed=s, m1=1, mbar2=3, n2=32, tracer=tracer) for s in range(4)]
    b = [render_ilfr(scene, mp=4, n=32, seed=s, tracer=tracer) for s in range(4)]
    assert a[0].metadata["samples_used"] == b[0].metadata["pass1_rays"]
    ia = np.stack([r.layers["indirect"].numpy() for r in a])
    ib = np.stack([r.layers["indirect"].numpy() for r in b])
    ma, mb = ia.mean(axis=(1, 2, 3)), ib.mean(axis=(1, 2, 3))
    z = (ma.mean() - mb.mean()) / np.sqrt(ma.var(ddof=1) / 4 + mb.var(ddof=1) / 4)
    assert abs(z) < 3, (ma, mb)
    ratio = ia.var(0, ddof=1).mean() / ib.var(0, ddof=1).mean()
    assert 0.8 < ratio < 1.25, ratio


class ToyCentreSampler(Sampler):
    """A sampler defined outside the package: all samples to the image centre column."""

    name = "toy_centre"
    needs = frozenset()

    def score(self, stage1):
        s = np.zeros((stage1.height, stage1.width))
        s[:, stage1.width // 2] = 1.0
        return s.ravel()


def test_external_sampler_runs_through_the_pipeline(cornell32, registry_snapshot):
    register_sampler(ToyCentreSampler)
    scene, tracer = cornell32
    r = render_adaptive(scene, {"type": "toy_centre"}, seed=0, m1=1, mbar2=1, n2=8, pool=False, tracer=tracer)
    alloc = r.layers["allocation"].numpy()
    assert alloc[:, 16].sum() == r.metadata["samples_used"] > 0
    assert alloc.sum() - alloc[:, 16].sum() == 0


def test_second_hit_distances_follow_the_aaf_definition(cornell32):
    scene, tracer = cornell32
    st1 = run_stage1(scene, tracer, {"z_min"}, seed=0, m1=3)
    s = st1.samples
    z = second_hit_distances(scene, s, scene.camera.num_pixels)
    p = int(s.pixel[0])
    d = np.linalg.norm(s.centre[s.pixel == p] - s.origin[s.pixel == p], axis=1)
    assert z["z_max"][p] == pytest.approx(d.max())
    assert z["z_min"][p] == pytest.approx(max(d.min(), 0.05 * scene.diagonal))


@pytest.mark.slow
def test_covariance_adaptive_beats_uniform_at_equal_samples():
    """The paper's Fig. 3 claim at equal indirect samples (M = 4): measured in results/fig3_quick.

    24 seeds: at 8 the test could not decide the claim. The effect, log(Var_u / Var_a) about 0.05-0.07, had a
    standard error of 0.028 there (z = 1.8 at seeds 0-7; z = 3.6 over seeds 8-23, run as an independent check), so
    z >= 2 held about half the time. At 24 seeds the expected z is about 3.5.
    """
    scene = builtin_scene("cornell_box", 64, 64)
    tracer = Tracer(scene)
    seeds = range(24)
    u = np.stack([render_ilfr(scene, mp=4, n=256, seed=k, tracer=tracer).layers["indirect"].numpy() for k in seeds])
    a = np.stack([render_adaptive(scene, "covariance", seed=k, m1=1, n1=16, mbar2=3, n2=256, tracer=tracer)
                  .layers["indirect"].numpy() for k in seeds])
    # paired over seeds: the jackknife se of log(Var_u / Var_a) (README, Method M12.5); claim held at z >= 2
    from reuse_torch.stats import jackknife

    both = np.stack([u, a], axis=1)
    e = jackknife(lambda x: np.log(x[:, 0].var(0, ddof=1).mean() / x[:, 1].var(0, ddof=1).mean()), both)
    assert e.z >= 2, e.text()


def test_stage1_moments_count_rays_that_made_no_sample():
    from reuse_torch.integrators.adaptive import ray_moments

    pixel = np.array([0, 0, 1])
    value = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0], [4.0, 4.0, 4.0]])
    rays = np.array([4, 1, 0])  # pixel 0: 2 of its 4 rays escaped (zeros)
    mean, var = ray_moments(pixel, value, rays)
    x = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0], [0, 0, 0], [0, 0, 0]])
    assert np.allclose(mean[0], x.mean(0)) and np.allclose(var[0], x.var(0, ddof=1) / 4)
    assert np.allclose(mean[1], 4.0) and np.all(var[1] == 0) and np.all(mean[2] == 0)


def test_covariance_var_sampler_runs_in_rounds(cornell32):
    """Rounds split the budget exactly and rescore on everything traced so far (the scores move)."""
    scene, tracer = cornell32
    r = render_adaptive(scene, "covariance_var", seed=0, m1=1, mbar2=2, n1=8, n2=8, rounds=2, tracer=tracer)
    m = r.metadata
    P_mask = int((r.layers["allocation"].numpy() > 0).sum())  # every masked pixel holds its stage-1 sample
    budget = int(round(2 * P_mask))
    assert m["round_budgets"] == [budget // 2 + budget % 2, budget // 2]
    assert m["samples_spent"] == P_mask + budget  # stage 1 (M_1 = 1 per masked pixel) + Mbar_2 P exactly
    assert m["samples_used"] == int(r.layers["allocation"].sum()) == m["samples_spent"]
    assert len(m["round_score_change"]) == 1 and 0.01 < m["round_score_change"][0] <= 1.0
    one = render_adaptive(scene, "covariance_var", seed=0, m1=1, mbar2=2, n1=8, n2=8, rounds=1, tracer=tracer)
    assert one.metadata["samples_spent"] == m["samples_spent"] and one.metadata["round_score_change"] == []
    assert not np.array_equal(one.layers["allocation"].numpy(), r.layers["allocation"].numpy())


def test_fallback_pixels_get_the_top_heuristic():
    """A pixel with no supported stage-1 ray has H_p = 0 by construction (A^2 = B); it must still get samples."""
    from reuse_torch.integrators.adaptive import fallback_heuristic

    h = np.array([0.0, 2.0, 5.0, 0.0, 1.0])
    fallback = np.array([True, False, False, True, False])
    mask = np.array([True, True, True, False, True])  # pixel 3 needs no indirect light
    out = fallback_heuristic(h, fallback, mask)
    assert out.tolist() == [5.0, 2.0, 5.0, 0.0, 1.0]
    assert fallback_heuristic(h, np.zeros(5, bool), mask) is h
    assert fallback_heuristic(np.zeros(2), np.array([True, False]), np.ones(2, bool)).tolist() == [1.0, 0.0]
