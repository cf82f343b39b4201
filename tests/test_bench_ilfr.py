"""scripts/bench_ilfr.py's normalisation of pass 2 by raw Embree (README, Method M13; issue 9, item 2)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_ilfr.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_ilfr", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pass2_in_raw_closest_hits_uses_the_rate_on_both_sides(bench):
    # 1200 ns per ray against raw closest hits of 100 ns before and 140 after: 1200 / 120
    assert bench.closest_hits_per_ray(1200.0, (100.0, 140.0)) == pytest.approx(10.0)


def test_the_rate_at_the_reference_is_the_issues_arithmetic(bench):
    # the issue's goal: 1.5 M rays/s on 2 cores at 0.2 us per closest hit is 2 / (1.5e6 * 0.2e-6) = 6.67 hits per ray
    assert bench.rate_at_reference(2 / (1.5e6 * 0.2e-6)) == pytest.approx(bench.GOAL_M_RAYS)
    assert bench.rate_at_reference(10.0) == pytest.approx(1.0)
    assert bench.rate_at_reference(10.0, closest_ns=100.0, cores=1) == pytest.approx(1.0)
