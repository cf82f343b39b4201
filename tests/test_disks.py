"""Tests for reuse_torch.reuse.radii: ILFR disk radii (README, Method M6, radii)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from reuse_torch.reuse.radii import compute_radii, knn_radii, shrink_radii

from .oracles import compute_radii_bruteforce
from .synthetic import cornell_like_samples

EPS = 1e-3


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def no_shrink_origins(h, n):
    """Origins so close to the centres that no segment has room for a crossing."""
    return h + 1e-6 * EPS * n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cornell_like_radii_match_bruteforce(seed):
    h, n, o = cornell_like_samples(600, seed)
    fast = compute_radii(h, n, o, EPS)
    slow = compute_radii_bruteforce(h, n, o, EPS)
    np.testing.assert_allclose(fast, slow, rtol=1e-13, atol=0)
    knn = np.maximum(knn_radii(h, n), EPS)
    assert (fast < knn).sum() > 10, "the shrink step should have acted"
    assert (fast <= knn).all()


@pytest.mark.parametrize("shape", ["cloud", "needle"])
def test_knn_exact_when_anisotropic_neighbours_are_far_in_euclidean_order(shape):
    """Normals along the spread of the points make the anisotropic 12 nearest lie beyond
    the Euclidean candidates, so the exact (ball) pass must run, and agree."""
    rng = np.random.default_rng(4)
    m = 1500
    if shape == "cloud":
        h, n = rng.random((m, 3)), unit(rng.normal(size=(m, 3)))
    else:
        h = np.column_stack([0.05 * rng.random((m, 2)), rng.random(m)])
        n = np.tile([0.0, 0.0, 1.0], (m, 1))
    np.testing.assert_allclose(np.maximum(knn_radii(h, n), EPS),
                               compute_radii_bruteforce(h, n, no_shrink_origins(h, n), EPS), rtol=1e-13, atol=0)


def test_knn_ball_fallback_is_exact(monkeypatch):
    """Rows still unsure after the largest candidate set are redone over a Euclidean ball."""
    import reuse_torch.reuse.radii as radii

    rng = np.random.default_rng(5)
    h, n = rng.random((800, 3)), unit(rng.normal(size=(800, 3)))
    reference = knn_radii(h, n)
    monkeypatch.setattr(radii, "_KNN_MAX_CAND", 16)  # a single pass of 3k + 4 candidates, then balls
    calls = []

    class CountingTree(radii.cKDTree):
        def query_ball_point(self, *args, **kwargs):
            calls.append(1)
            return super().query_ball_point(*args, **kwargs)

    monkeypatch.setattr(radii, "cKDTree", CountingTree)
    np.testing.assert_array_equal(radii.knn_radii(h, n), reference)
    assert len(calls) > 10


def test_knn_radius_by_hand():
    # 13 points on a line along x, normals +z: the anisotropic metric is Euclidean here;
    # the 12 nearest of point 0 (itself included) reach x = 11
    h = np.column_stack([np.arange(13.0), np.zeros(13), np.zeros(13)])
    n = np.tile([0.0, 0.0, 1.0], (13, 1))
    r = knn_radii(h, n)
    assert r[0] == 11.0 and r[6] == 6.0
    # one point 2.5 above point 6 along the normal: anisotropic distance 7.5 > 6 keeps it out
    h2 = np.vstack([h, [[6.0, 0.0, 2.5]]])
    n2 = np.tile([0.0, 0.0, 1.0], (14, 1))
    assert knn_radii(h2, n2)[6] == 6.0  # Euclidean (2.5) it would displace x = 0 or 12 and give 5


def test_shrink_by_a_hand_made_segment():
    # disk 0 in the plane z = 0, R = 1; segment 1 runs from (0.3, 0, 1) down to (0.3, 0, -1)
    # and crosses it at 0.3 from its centre
    h = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, -1.0]])
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    o = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0]])
    r = np.array([1.0, 1.0])
    np.testing.assert_allclose(shrink_radii(h, n, o, r, EPS), [0.3, 1.0], rtol=1e-15)
    # a crossing farther than R, or within eps of the segment's end, leaves the radius alone
    np.testing.assert_array_equal(shrink_radii(h, n, o, np.array([0.25, 1.0]), EPS), [0.25, 1.0])
    h_end = h.copy()
    h_end[1, 2] = -0.5 * EPS  # segment 1 now ends half an eps past disk 0's plane
    np.testing.assert_array_equal(shrink_radii(h_end, n, o, r, EPS), r)


def test_r_max_clamp_and_its_order_with_shrink():
    h, n, o = cornell_like_samples(300, 5)
    free = compute_radii(h, n, o, EPS)
    r_max = 0.5 * np.median(free)
    clamped = compute_radii(h, n, o, EPS, r_max=r_max)
    np.testing.assert_allclose(clamped, np.minimum(free, r_max), rtol=1e-15)
    np.testing.assert_allclose(clamped, compute_radii_bruteforce(h, n, o, EPS, r_max=r_max), rtol=1e-13)


@pytest.mark.parametrize("m", [2, 5, 11, 12])
def test_fewer_samples_than_k_use_all(m):
    rng = np.random.default_rng(m)
    h, n = rng.random((m, 3)), unit(rng.normal(size=(m, 3)))
    o = h + 0.3 * n
    np.testing.assert_allclose(compute_radii(h, n, o, EPS), compute_radii_bruteforce(h, n, o, EPS), rtol=1e-13)
    # with all points as neighbours, R_k is the Euclidean distance to the anisotropically farthest
    d = h[None] - h[:, None]
    aniso = (d * d).sum(-1) + 8.0 * np.einsum("ijk,ik->ij", d, n) ** 2
    expected = np.linalg.norm(d[np.arange(m), aniso.argmax(1)], axis=1)
    np.testing.assert_allclose(knn_radii(h, n), expected, rtol=1e-13)


def test_degenerate_inputs_keep_radii_positive():
    assert compute_radii(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), EPS).shape == (0,)
    one = compute_radii([[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]], EPS)
    assert one.tolist() == [EPS]
    # 20 copies of one point and 5 others: the copies' 12 nearest are all at distance 0
    rng = np.random.default_rng(0)
    h = np.vstack([np.tile([0.5, 0.5, 0.0], (20, 1)), rng.random((5, 3))])
    n = np.tile([0.0, 0.0, 1.0], (25, 1))
    o = h + n
    r = compute_radii(h, n, o, EPS)
    assert (r > 0).all() and (r[:20] == EPS).all()
    np.testing.assert_allclose(r, compute_radii_bruteforce(h, n, o, EPS), rtol=1e-13)
    with pytest.raises(ValueError):
        compute_radii(h, n, o, 0.0)


def test_torch_input_and_determinism():
    h, n, o = cornell_like_samples(400, 9)
    ref = compute_radii(h, n, o, EPS)
    assert np.array_equal(compute_radii(h, n, o, EPS), ref)
    assert np.array_equal(compute_radii(*map(torch.from_numpy, (h, n, o)), EPS), ref)


def test_disks_of_a_real_pass_1_carry_the_bruteforce_radii():
    """Disks.build on ILFR's own pass-1 samples gives exactly the radii of README M6.2 (KNN, then shrink), nothing
    scaled after: end-to-end tests are nearly blind to a radius factor under the scene-guided query (M6.7)."""
    from reuse_torch.integrators.ilfr import sample_indirect
    from reuse_torch.reuse.disks import Disks
    from reuse_torch.scene import get_scene
    from reuse_torch.tracer import Tracer

    scene = get_scene("cornell_box", 16, 16)
    tracer = Tracer(scene)
    samples = sample_indirect(scene, tracer, np.full(256, 2), 5)
    disks = Disks.build(samples, scene.epsilon)
    slow = compute_radii_bruteforce(samples.centre, samples.normal, samples.origin, scene.epsilon)
    np.testing.assert_allclose(disks.radii, slow, rtol=1e-13, atol=0)
