"""scripts/bench_ilfr.py's normalisation of pass 2 by raw Embree (README, Method M13; issue 9, item 2)."""

from __future__ import annotations

import pytest

from .script_loader import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_ilfr")


def test_pass2_in_raw_closest_hits_uses_the_rate_on_both_sides(bench):
    # 1200 ns per ray against raw closest hits of 100 ns before and 140 after: 1200 / 120
    assert bench.closest_hits_per_ray(1200.0, (100.0, 140.0)) == pytest.approx(10.0)


def test_the_rate_at_the_reference_is_the_issues_arithmetic(bench):
    # the issue's goal: 1.5 M rays/s on 2 cores at 0.2 us per closest hit is 2 / (1.5e6 * 0.2e-6) = 6.67 hits per ray
    assert bench.rate_at_reference(2 / (1.5e6 * 0.2e-6)) == pytest.approx(bench.GOAL_M_RAYS)
    assert bench.rate_at_reference(10.0) == pytest.approx(1.0)
    assert bench.rate_at_reference(10.0, closest_ns=100.0, cores=1) == pytest.approx(1.0)


def test_the_reference_is_sampled_after_every_block_of_pass_2(bench, cornell_small):
    """EmbreeBetweenBlocks, pass 2's progress in the bench, times one burst of raw closest hits per block: the
    reference rate side by side with pass 2 (README, Method M13, "the reference side by side")."""
    import numpy as np

    from reuse_torch.integrators import ilfr
    from reuse_torch.reuse.disks import Disks

    scene, tracer = cornell_small
    P, n = scene.camera.num_pixels, 4
    samples = ilfr.sample_indirect(scene, tracer, np.full(P, 1), 1)
    disks = Disks.build(samples, scene.epsilon)
    between = bench.EmbreeBetweenBlocks(tracer, scene, rays=256)
    ilfr.reconstruct(scene, tracer, disks, n, 2, progress=between, rays_per_chunk=100 * n)
    blocks = -(-P // 100)
    assert blocks > 1 and between.hits == blocks * 256
    wall_ns, cpu_ns = between.closest_ns()
    assert wall_ns > 0 and cpu_ns >= 0 and between.wall > 0
