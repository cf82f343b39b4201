"""The shared work counter of the per-ray kernels (README, Method M13, "work taken from a shared counter")."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from reuse_torch.work_queue import new_counter, take


@numba.njit(parallel=True)
def _take_all(n_items, threads, work, taken, thread_of):
    """Each of ``threads`` items takes items until none is left; taken[i] counts how often item i was handed out."""
    counter = new_counter()
    for t in numba.prange(threads):
        while True:
            i = take(counter)
            if i >= n_items:
                break
            a = 1.0
            for _ in range(work):  # enough work per item that every thread gets some
                a = a * 0.9999 + 1e-9
            taken[i] += 1 + int(a > 2.0)
            thread_of[i] = numba.get_thread_id()


@pytest.mark.parametrize("threads", [1, 2, 3, 64])
def test_every_item_is_taken_exactly_once(threads):
    n = 4000
    taken, thread_of = np.zeros(n, np.int64), np.full(n, -1, np.int64)
    _take_all(n, threads, 20000, taken, thread_of)
    assert (taken == 1).all()
    if threads > 1 and numba.get_num_threads() > 1:
        assert len(np.unique(thread_of)) > 1  # the threads share the work: it is not one prange item's alone


def test_counts_from_zero_one_at_a_time():
    c = new_counter()
    assert [take(c) for _ in range(3)] == [0, 1, 2] and c[0] == 3
