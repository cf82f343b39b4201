"""Photon mapping with final gathering (README, Method M9): analytic irradiance, energy, furnace, convergence,
the photon reuse matrix against its double sum, determinism, adaptive gather rays, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reuse_torch import rng
from reuse_torch.camera import Camera
from reuse_torch.cli import main
from reuse_torch.errors import InputError
from reuse_torch.integrators import get_method, render_path, render_photon
from reuse_torch.integrators.photon import PhotonParams, final_gather, gather_rays
from reuse_torch.io import read_exr
from reuse_torch.reuse import photon_map as pm
from reuse_torch.scene import Material, Scene, builtin_scene
from reuse_torch.scene.geometry import quad
from reuse_torch.tracer import Tracer

from .conftest import furnace_scene
from .oracles import heuristic_bruteforce

LUMA = np.array([0.2126, 0.7152, 0.0722])


@pytest.fixture(scope="module")
def cornell8():
    scene = builtin_scene("cornell_box", 8, 8)
    return scene, Tracer(scene)


# ----------------------------------------------------------------------------- the photon map
def _plane_under_square_light(a: float = 0.5, h: float = 1.0, le: float = 2.0, two_sided: bool = False) -> Scene:
    light = quad((-a, h, -a), (a, h, -a), (a, h, a), (-a, h, a), facing=(0, -1, 0))
    s = 20.0
    plane = quad((-s, 0, -s), (s, 0, -s), (s, 0, s), (-s, 0, s), facing=(0, 1, 0))
    cam = Camera((0, 3, -3), (0, 0, 0), (0, 1, 0), 60.0, 8, 8)
    return Scene.from_meshes("plane", [(light, Material("light", (0, 0, 0), (le,) * 3, two_sided)),
                                       (plane, Material("plane", (0.5, 0.5, 0.5)))], cam)


def _irradiance_below_square(x: np.ndarray, z: np.ndarray, a: float, h: float, le: float) -> np.ndarray:
    """Exact irradiance at (x, 0, z) under a square [-a, a]^2 at height h of radiance le: pi le F, with F the
    form factor of a differential area to a parallel rectangle, summed over the four rectangles at the foot."""
    def corner(X, Y):
        X, Y = X / h, Y / h
        return (X / np.sqrt(1 + X * X) * np.arctan(Y / np.sqrt(1 + X * X))
                + Y / np.sqrt(1 + Y * Y) * np.arctan(X / np.sqrt(1 + Y * Y))) / (2 * math.pi)
    return math.pi * le * sum(corner(a - sx * x, a - sz * z) for sx in (1, -1) for sz in (1, -1))


@pytest.mark.parametrize("kernel", pm.KERNELS)
def test_photon_map_reproduces_the_analytic_irradiance_under_a_square_light(kernel):
    """Direct photons (min_bounce 0) on a large plane: the kNN estimate at 49 points whose disks do not
    overlap (so the estimates are independent) matches the exact irradiance; the test is a z-test on the
    mean ratio with the measured spread (sigma ~ 1/sqrt(k - 1) per point)."""
    a, h, le = 0.5, 1.0, 2.0
    scene = _plane_under_square_light(a, h, le)
    pmap = pm.trace_photons(scene, Tracer(scene), 200_000, seed=3, min_bounce=0)
    g = np.linspace(-0.3, 0.3, 7)
    x, z = (v.ravel() for v in np.meshgrid(g, g))
    pts = np.stack([x, np.zeros_like(x), z], 1)
    w = pm.estimate_weights(pmap, pts, np.tile([0.0, 1.0, 0.0], (len(x), 1)), k=200, r_max=None, kernel=kernel)
    assert w.radius.max() < 0.05  # disks 0.1 apart: independent estimates
    ratio = pm.irradiance(pmap, w)[:, 0] / _irradiance_below_square(x, z, a, h, le)
    se = ratio.std(ddof=1) / math.sqrt(len(ratio))
    assert 0.03 < ratio.std(ddof=1) < 0.2  # the expected kNN noise, ~1/sqrt(k - 1) = 7 % (box)
    assert abs(ratio.mean() - 1.0) < 4 * se, (ratio.mean(), se)


def test_estimate_leaves_out_the_kth_photon_and_respects_r_max():
    """Hand-made photons on a line: r is the k-th distance, that photon and farther ones get no weight;
    with r_max below it, r = r_max and every photon inside counts; back-facing photons count toward k only."""
    pos = np.array([[0.1 * (j + 1), 0.0, 0.0] for j in range(6)])
    nrm = np.tile([0.0, 1.0, 0.0], (6, 1))
    nrm[1] = [0.0, -1.0, 0.0]  # the second photon faces away
    pmap = pm.PhotonMap(pos, nrm, np.ones((6, 3)), 6, np.full(3, 6.0), 6)
    y, ny = np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]])
    w = pm.estimate_weights(pmap, y, ny, k=4, r_max=None)
    assert w.radius[0] == pytest.approx(0.4) and sorted(w.photon) == [0, 2]
    assert np.allclose(w.weight, 1 / (math.pi * 0.16))
    w = pm.estimate_weights(pmap, y, ny, k=4, r_max=0.35)
    assert w.radius[0] == 0.35 and sorted(w.photon) == [0, 2]
    assert np.allclose(pm.kernel_weight(np.array([0.0]), np.array([1.0]), "cone"), 3 / math.pi)


def test_emitted_photon_power_is_the_emitters_power():
    """sum over photons of Phi = sum_e pi A_e L_e (1 + two_sided_e), exactly (per triangle)."""
    for scene in (builtin_scene("cornell_box", 8, 8), _plane_under_square_light(two_sided=True)):
        tracer = Tracer(scene)
        _, _, power, e = pm.emit(scene, tracer, 1000, rng.stream_key(0, rng.PASS_PHOTON))
        expect = pm.emitted_power(scene)
        assert np.allclose(power.sum(0), expect, rtol=1e-12)
        em = scene.emitters()
        area = scene.areas()[em.index].numpy()
        le = em.emission.numpy()
        sides = 1 + em.two_sided.numpy()
        assert np.allclose(expect, (math.pi * (area * sides)[:, None] * le).sum(0))
        assert np.allclose(np.bincount(e, minlength=len(area)) / 1000, em.pmf.numpy(), atol=2e-3)  # stratified


def test_two_sided_emitters_send_photons_both_ways():
    scene = _plane_under_square_light(two_sided=True)
    _, d, _, _ = pm.emit(scene, Tracer(scene), 4000, rng.stream_key(1, rng.PASS_PHOTON))
    up = (d[:, 1] > 0).float().mean().item()
    assert abs(up - 0.5) < 4 * math.sqrt(0.25 / 4000)


# ----------------------------------------------------------------------------- the method
def test_white_furnace():
    """Closed box, albedo a, emission Le everywhere: Le / (1 - a). Photon tracing in a closed box loses no
    power; the kNN estimate is uniform but darker within r of the box's edges, hence the many photons."""
    a, le = 0.5, np.array([1.0, 0.5, 0.25])
    scene = furnace_scene(a, tuple(le))
    r = render_photon(scene, seed=1, ppp=400, k=50, n=16)
    mean = r.image.reshape(-1, 3).mean(0).numpy()
    assert np.allclose(mean, le / (1 - a), rtol=0.03), mean
    ind = r.layers["indirect"].reshape(-1, 3).mean(0).numpy()
    assert np.allclose(ind, a * a * le / (1 - a), rtol=0.06), ind  # the part the photons carry (and NEE at y)


@pytest.mark.slow
def test_bias_shrinks_as_photons_grow_toward_the_path_tracer():
    """Cornell box, k fixed: the indirect mean's error against the path tracer falls with the photon count
    (the radius shrinks), below 2 % at 256 photons per pixel. (At 1-4 photons per pixel the radius is held
    at r_max and the error does not move: measured 2.3 %, 2.0 %, then 2.9 %, 1.6 %, 0.9 % at 16, 64, 256.)"""
    scene = builtin_scene("cornell_box", 24, 24)
    tracer = Tracer(scene)
    ref = render_path(scene, 1024, seed=5, tracer=tracer).layers["indirect"].mean().item()
    err = [abs(render_photon(scene, seed=0, tracer=tracer, ppp=ppp, k=50, n=32).layers["indirect"].mean().item()
               - ref) / ref for ppp in (16, 64, 256)]
    assert err[0] > err[1] > err[2] and err[2] < 0.02, err


def test_bias_shrinks_small():
    """The default-suite version: 16x more photons (k fixed), a smaller radius and a smaller error."""
    scene = builtin_scene("cornell_box", 24, 24)
    tracer = Tracer(scene)
    ref = render_path(scene, 1024, seed=5, tracer=tracer).layers["indirect"].mean().item()
    r1, r2 = (render_photon(scene, seed=0, tracer=tracer, ppp=ppp, k=50, n=32) for ppp in (16, 256))
    assert r2.metadata["mean_radius"] < 0.6 * r1.metadata["mean_radius"]
    e1, e2 = (abs(r.layers["indirect"].mean().item() - ref) / ref for r in (r1, r2))
    assert e2 < 0.5 * e1 and e2 < 0.02, (e1, e2)


def test_photon_reuse_matrix_matches_its_double_sum(cornell8):
    """H_p from the shared matrix code equals the paper's double sum over the pixel's gather rays on
    luminance weights w = Y(rho_x rho_y K / pi); the photon part of the image equals sum_i sum_q w Phi / N."""
    scene, tracer = cornell8
    p = PhotonParams(ppp=2.0, n=6, k=12)
    pmap = pm.trace_photons(scene, tracer, p.photons(scene.camera.num_pixels), seed=4)
    counts = np.full(scene.camera.num_pixels, p.n)
    got = final_gather(scene, tracer, pmap, counts, 4, p, keep_matrices=True)
    key = rng.stream_key(4, rng.PASS_PHOTON, 1)
    pixels = np.arange(scene.camera.num_pixels)
    g = gather_rays(scene, tracer, pmap, pixels, counts, key, p)
    ray_of_row = np.full(len(g.local), -1)
    ray_of_row[g.rows] = np.arange(len(g.rows))
    checked = 0
    for px in pixels:
        rays = np.flatnonzero(g.local == px)
        dense = np.zeros((len(rays), 3, pmap.num_photons))
        for j, r in enumerate(rays):
            row = ray_of_row[r]
            if row < 0:
                continue
            lo, hi = g.weights.ptr[row], g.weights.ptr[row + 1]
            for q, k in zip(g.weights.photon[lo:hi], g.weights.weight[lo:hi]):
                dense[j, :, q] += g.rho[row] * k
        used = np.flatnonzero(dense.any((0, 1)))
        lum = np.einsum("c,icq->iq", LUMA, dense[:, :, used])
        assert got.terms.heuristic[px] == pytest.approx(heuristic_bruteforce(lum), rel=1e-12, abs=1e-300)
        photon_part = np.einsum("icq,qc->c", dense, pmap.power) / p.n
        nee = g.nee_y[rays].sum(0) / p.n
        assert np.allclose(got.indirect[px], photon_part + nee, rtol=1e-12, atol=1e-300)
        assert got.photons_per_pixel[px] == len(used)
        checked += bool(len(used))
    assert checked > 20 and got.terms.heuristic.max() > 0


def test_variance_maps_and_layers(cornell8):
    scene, tracer = cornell8
    r = render_photon(scene, seed=0, tracer=tracer, ppp=2, n=8, variance_maps=True)
    assert {"image", "direct", "indirect", "heuristic", "photons_per_pixel", "gather_rays", "V", "C",
            "predicted_variance"} <= set(r.layers)
    assert np.allclose(r.layers["predicted_variance"], r.layers["V"] + r.layers["C"])
    assert (r.layers["C"] >= 0).all() and r.layers["C"].sum() > 0


def test_deterministic_by_seed_however_chunked(cornell8):
    scene, tracer = cornell8
    p = PhotonParams(ppp=2.0, n=8)
    pmap = pm.trace_photons(scene, tracer, p.photons(64), seed=9)
    counts = np.full(64, 8)
    a = final_gather(scene, tracer, pmap, counts, 9, p)
    b = final_gather(scene, Tracer(scene, threads=1), pmap, counts, 9, p, rays_per_chunk=40)
    assert np.array_equal(a.indirect, b.indirect) and np.array_equal(a.terms.heuristic, b.terms.heuristic)
    r1, r2 = (render_photon(scene, seed=s, tracer=tracer, ppp=2, n=8) for s in (9, 9))
    r3 = render_photon(scene, seed=10, tracer=tracer, ppp=2, n=8)
    for k in r1.layers:
        assert np.array_equal(r1.layers[k], r2.layers[k]), k
    assert not np.array_equal(r1.layers["indirect"], r3.layers["indirect"])


def test_covariance_gather_allocation_keeps_the_budget(cornell8):
    """gather_sampler covariance: N x P rays in all, each pixel at least max(floor, N_1), more where H_p is high."""
    scene, tracer = cornell8
    r = render_photon(scene, seed=0, tracer=tracer, ppp=2, n=16, gather_sampler="covariance", n1=4, floor=6)
    n_p = r.layers["gather_rays"].numpy().ravel()
    assert n_p.sum() == 16 * 64 and n_p.min() >= 6 and n_p.max() > 16
    u = render_photon(scene, seed=0, tracer=tracer, ppp=2, n=16)
    assert np.array_equal(u.layers["gather_rays"].numpy().ravel(), np.full(64, 16.0))
    with pytest.raises(InputError, match="floor"):
        get_method("photon").check_inputs(PhotonParams(n=8, floor=9, gather_sampler="covariance", n1=4))


def test_cli_renders_photon_and_validates_its_parameters(tmp_path, capsys):
    assert main(["render", "cornell_box", "--method", "photon", "--ppp", "1", "--n", "4", "--k", "20",
                 "--kernel", "cone", "--width", "8", "--height", "8", "--out", str(tmp_path), "--quiet"]) == 0
    layers, meta = read_exr(tmp_path / "cornell_box_photon_ppp1_n4_s0.exr")
    assert {"heuristic", "photons_per_pixel"} <= set(layers) and meta["kernel"] == "cone"
    for flags, needle in ((["--k", "1"], "--k"), (["--kernel", "gauss"], "--kernel"), (["--ppp", "0"], "--ppp"),
                          (["--r-max", "-1"], "--r-max")):
        try:
            rc = main(["render", "cornell_box", "--method", "photon", *flags, "--out", str(tmp_path), "--quiet"])
        except SystemExit as e:  # argparse's own check of a flag's choices
            rc = e.code
        assert rc == 2 and needle in capsys.readouterr().err


def test_predicted_variance_matches_the_spread_over_photon_seeds(cornell8):
    """Gather rays held fixed, photons re-shot with 24 seeds: (V + C) / N^2 with Var[Phi_q] = Phi_q^2
    (Campbell's theorem) predicts the per-pixel variance of the indirect image; it ignores the randomness of
    the kNN radius, so the check is on the median ratio and a factor of 3 per pixel (it fails by orders of
    magnitude for Var[Phi] = Phi or 0). Measured at 16x16 and 32 seeds: median 0.69-0.87."""
    scene, tracer = cornell8
    P = scene.camera.num_pixels
    p = PhotonParams(ppp=8.0, n=8, variance_maps=True)
    vals, preds = [], []
    for s in range(24):
        pmap = pm.trace_photons(scene, tracer, p.photons(P), seed=100 + s)
        g = final_gather(scene, tracer, pmap, np.full(P, p.n), 0, p)
        vals.append(g.indirect)
        preds.append(g.terms.predicted_variance(np.full(P, float(p.n))))
    measured = np.var(np.array(vals), axis=0, ddof=1).mean(1)
    predicted = np.mean(preds, axis=0).mean(1)
    ok = predicted > 0
    ratio = predicted[ok] / np.maximum(measured[ok], 1e-300)
    assert ok.sum() > 40 and 0.5 < np.median(ratio) < 1.5, np.median(ratio)
    assert np.mean((ratio > 1 / 3) & (ratio < 3)) > 0.85
