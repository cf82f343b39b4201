"""scripts/bench_time_vs_error.py's bookkeeping: repeats keep each point's fastest time and must reproduce it."""

from __future__ import annotations

import pytest

from .script_loader import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_time_vs_error")


def _row(bench, t, rmse=0.1, method=None):
    return {"scene": "s", "method": method or bench.PT, "rate": 16, "budget": "16 spp", "time_s": t, "time_max_s": t,
            "rmse": rmse, "rmse_indirect": rmse / 2}


def test_repeats_keep_the_fastest_and_the_slowest_time(bench):
    points: dict = {}
    for t in (3.0, 2.0, 5.0):
        bench._keep_fastest(points, _row(bench, t))
    (row,) = points.values()
    assert (row["time_s"], row["time_max_s"]) == (2.0, 5.0)


def test_a_repeat_with_another_image_stops_the_bench(bench):
    points: dict = {}
    bench._keep_fastest(points, _row(bench, 1.0))
    with pytest.raises(SystemExit, match="not reproducible"):
        bench._keep_fastest(points, _row(bench, 1.0, rmse=0.2))
    # Mitsuba's own seeding is not ours to check: its repeats only merge their times
    bench._keep_fastest(points, _row(bench, 1.0, method=bench.MITSUBA))
    bench._keep_fastest(points, _row(bench, 0.5, rmse=0.3, method=bench.MITSUBA))
    assert points["s", bench.MITSUBA, 16]["time_s"] == 0.5


def test_the_verdict_interpolates_on_the_log_log_curve(bench):
    pts = [{"time_s": 1.0, "rmse": 0.4}, {"time_s": 4.0, "rmse": 0.2}]
    assert bench.time_to_reach(pts, 0.2, "rmse") == pytest.approx(4.0)
    assert bench.time_to_reach(pts, 0.1, "rmse") == pytest.approx(16.0)  # past the last point at t^-1/2
    assert bench.time_to_reach(pts, 0.2828427, "rmse") == pytest.approx(2.0, rel=1e-5)


def _pairs(ratios, d_err):
    return [{"t_path": 10.0, "t_adaptive": 10.0 * q, "rmse_path": 0.05, "rmse_adaptive": 0.05 - d}
            for q, d in zip(ratios, d_err)]


def test_the_paired_verdict_needs_both_sub_claims():
    paired = load_script("bench_time_vs_error_paired")
    fast, below = [0.40, 0.42, 0.41, 0.43], [1e-3, 2e-3, 1.5e-3, 1.2e-3]
    v = paired.verdict(_pairs(fast, below), 0.5)
    assert v["ratio"].value == pytest.approx(0.415) and v["time"].z > 2 and v["error"].z > 2
    assert v["verdict"] == "held"
    # faster, but its error is not below the path tracer's
    assert paired.verdict(_pairs(fast, [1e-3, -1e-3, 5e-4, -4e-4]), 0.5)["verdict"] == "partly held (rest not resolved)"
    assert paired.verdict(_pairs(fast, [-x for x in below]), 0.5)["verdict"] == "partly held"
    assert paired.verdict(_pairs([0.45, 0.55, 0.47, 0.52], below), 0.5)["verdict"] == "partly held (rest not resolved)"
    assert paired.verdict(_pairs([0.60, 0.62, 0.61, 0.63], below), 0.5)["verdict"] == "partly held"
    assert paired.verdict(_pairs([0.60, 0.62, 0.61, 0.63], [-x for x in below]), 0.5)["verdict"] == "not held"
