"""Property tests of reuse_torch.samplers.allocation.allocate (README, Method M7, allocation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from reuse_torch.samplers import allocate

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
pos_float = st.floats(min_value=1e-6, max_value=1e6)
score_lists = st.lists(st.one_of(any_float, st.just(0.0), pos_float), min_size=1, max_size=40)
budgets = st.integers(min_value=0, max_value=400)
fast = settings(max_examples=150, deadline=None)


def real_targets(scores: np.ndarray, budget: int) -> np.ndarray:
    """r_p = B s_p / sum s (the test's own version, no cap, no floor)."""
    return budget * scores / math.fsum(scores)


def water_level_targets(s: np.ndarray, budget: int, cap: int) -> np.ndarray:
    """Water-filled targets by bisection on the level L: r_p = min(cap, L s_p), sum r = budget.

    If the positive-score pixels cannot take the budget, they sit at cap and
    the zero-score pixels share the rest equally (an independent reference).
    """
    pos = s > 0
    r = np.zeros_like(s)
    if cap * pos.sum() <= budget:
        r[pos] = cap
        r[~pos] = (budget - cap * pos.sum()) / max((~pos).sum(), 1)
        return r
    lo, hi = 0.0, cap / s[pos].min()
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.minimum(cap, mid * s[pos]).sum() < budget else (lo, mid)
    r[pos] = np.minimum(cap, hi * s[pos])
    return r


@fast
@given(score_lists, budgets)
def test_counts_are_int64_nonnegative_and_sum_to_budget(scores, budget):
    k = allocate(np.array(scores), budget)
    assert k.dtype == np.int64 and k.shape == (len(scores),)
    assert (k >= 0).all()
    assert int(k.sum()) == budget


@fast
@given(st.lists(st.one_of(st.just(0.0), pos_float), min_size=1, max_size=40), budgets)
def test_within_one_sample_of_proportional(scores, budget):
    s = np.array(scores)
    assume(s.sum() > 0)
    k = allocate(s, budget)
    # |k_p - r_p| < 1; 1e-9 absorbs the rounding of r itself
    assert np.all(np.abs(k - real_targets(s, budget)) < 1 + 1e-9)
    assert (k[s == 0] == 0).all()


@fast
@given(st.lists(pos_float, min_size=2, max_size=40, unique=True), budgets, st.randoms(use_true_random=False))
def test_permutation_stability(scores, budget, rnd):
    """'Stable under permutation': if the real targets' fractional parts are pairwise
    distinct (no ties to break), allocate(scores[perm])[inv_perm] == allocate(scores) exactly."""
    s = np.array(scores)
    frac = np.sort(np.modf(real_targets(s, budget))[0])
    assume(np.all(np.diff(frac) > 1e-6))
    perm = np.array(rnd.sample(range(len(s)), len(s)))
    inv = np.argsort(perm)
    np.testing.assert_array_equal(allocate(s[perm], budget)[inv], allocate(s, budget))


def test_ties_go_to_lower_pixel_index():
    np.testing.assert_array_equal(allocate(np.ones(5), 7), [2, 2, 1, 1, 1])
    # equal fractional parts (0.5 each) but different targets: the lower index wins
    np.testing.assert_array_equal(allocate(np.array([1.0, 3.0]), 2), [1, 1])      # r = 0.5, 1.5
    np.testing.assert_array_equal(allocate(np.array([3.0, 1.0]), 2), [2, 0])      # r = 1.5, 0.5
    # a by-hand Hamilton example: r = 10 * (0.5, 0.3, 0.2) = (5, 3, 2) exact; r = 7 * (...) = (3.5, 2.1, 1.4)
    np.testing.assert_array_equal(allocate(np.array([5.0, 3.0, 2.0]), 10), [5, 3, 2])
    np.testing.assert_array_equal(allocate(np.array([5.0, 3.0, 2.0]), 7), [4, 2, 1])


@fast
@given(st.integers(1, 40), budgets, st.sampled_from([0.0, math.nan, -1.0, -math.inf, "mixed"]))
def test_degenerate_scores_spread_uniformly(P, budget, fill):
    s = np.array([math.nan, -2.0, 0.0, -math.inf] * P)[:P] if fill == "mixed" else np.full(P, fill)
    k = allocate(s, budget)
    assert k.sum() == budget and k.max() - k.min() <= 1
    np.testing.assert_array_equal(k, budget // P + (np.arange(P) < budget % P))


@fast
@given(score_lists, budgets, st.data())
def test_mask_respected(scores, budget, data):
    s = np.array(scores)
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=len(s), max_size=len(s))))
    assume(mask.any())
    k = allocate(s, budget, mask=mask)
    assert k.sum() == budget and (k[~mask] == 0).all()
    good = mask & np.isfinite(s) & (s > 0)
    if not good.any():  # nothing scored inside the mask: uniform over it
        assert k[mask].max() - k[mask].min() <= 1


@fast
@given(st.lists(st.one_of(st.just(0.0), pos_float), min_size=1, max_size=30), st.integers(0, 6), st.data())
def test_cap_water_filling(scores, cap, data):
    s = np.array(scores)
    budget = data.draw(st.integers(0, cap * len(s)))
    k = allocate(s, budget, cap=cap)
    assert k.sum() == budget and (k <= cap).all() and (k >= 0).all()
    r = water_level_targets(s, budget, cap) if s.sum() > 0 else np.full(len(s), budget / len(s))
    assert np.all(np.abs(k - r) < 1 + 1e-6)


def test_cap_by_hand():
    # r = 10 * (8, 1, 1) / 10 = (8, 1, 1) -> cap 4 fixes pixel 0; the other 6 split 1:1 -> (4, 3, 3)
    np.testing.assert_array_equal(allocate(np.array([8.0, 1.0, 1.0]), 10, cap=4), [4, 3, 3])
    # positives full, the rest goes to the zero-score pixels uniformly
    np.testing.assert_array_equal(allocate(np.array([5.0, 0.0, 0.0]), 7, cap=3), [3, 2, 2])
    # per-pixel caps
    np.testing.assert_array_equal(allocate(np.array([1.0, 1.0, 1.0]), 6, cap=np.array([0, 2, 9])), [0, 2, 4])


@fast
@given(st.lists(st.one_of(st.just(0.0), pos_float), min_size=1, max_size=30), st.integers(0, 5), st.integers(0, 200))
def test_floor_respected(scores, k_min, extra):
    s = np.array(scores)
    budget = k_min * len(s) + extra
    k = allocate(s, budget, floor=k_min)
    assert k.sum() == budget and (k >= k_min).all()
    if s.sum() > 0:  # above the floor, proportional to the score
        assert np.all(np.abs(k - k_min - real_targets(s, extra)) < 1 + 1e-9)


def test_floor_and_cap_together_by_hand():
    # floor 1 each (3 of 8); the other 5 by score (3, 1, 0) with room cap - floor = 2:
    # r = 5 * (0.75, 0.25, 0) = (3.75, 1.25, 0) -> pixel 0 fixed at 2; 3 left all go to pixel 1 -> over, fixed at 2;
    # the last 1 goes to the zero-score pixel 2 -> extra (2, 2, 1), counts (3, 3, 2)
    np.testing.assert_array_equal(allocate(np.array([3.0, 1.0, 0.0]), 8, cap=3, floor=1), [3, 3, 2])


@pytest.mark.parametrize("kwargs, match", [
    (dict(budget=-1), "non-negative"),
    (dict(budget=2.5), "non-negative integer"),
    (dict(budget=5, floor=2), "floor"),              # 5 < 2 * 3
    (dict(budget=10, cap=3), "cap"),                 # 10 > 3 * 3
    (dict(budget=4, cap=1, floor=2), "cap < floor"),
    (dict(budget=7, cap=2, mask=np.array([True, True, False])), "cap"),   # 7 > 2 * 2 masked
    (dict(budget=1, mask=np.zeros(3, bool)), "mask"),
    (dict(budget=1, floor=-1), "floor"),
])
def test_infeasible_or_bad_input_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        allocate(np.ones(3), **kwargs)


def test_feasible_edges():
    np.testing.assert_array_equal(allocate(np.ones(3), 9, cap=3), [3, 3, 3])
    np.testing.assert_array_equal(allocate(np.ones(3), 6, floor=2), [2, 2, 2])
    np.testing.assert_array_equal(allocate(np.ones(3), 0, mask=np.zeros(3, bool)), [0, 0, 0])


@fast
@given(score_lists, budgets)
def test_deterministic(scores, budget):
    s = np.array(scores)
    np.testing.assert_array_equal(allocate(s, budget), allocate(s.copy(), budget))


def test_large_image_fast_and_exact():
    rng = np.random.default_rng(1)
    s = rng.lognormal(0.0, 3.0, 512 * 512)
    B = 7 * s.size
    k = allocate(s, B, cap=100)
    assert k.sum() == B and k.max() <= 100
