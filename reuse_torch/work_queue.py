"""A shared counter that hands out work items to a parallel loop's threads (README, Method M13, "work taken").

Numba's OpenMP layer splits a ``prange`` statically: each thread gets one
contiguous range of the items, fixed before the loop starts (and
``numba.set_parallel_chunksize`` does not change that with this layer). On a
shared machine the threads also run at unequal speeds for stretches, so even
an even split leaves one waiting. The per-ray kernels therefore run
one ``prange`` item per thread, and each thread takes the next block of
work from a counter with an atomic fetch-and-add until none is left
(dynamic scheduling, OpenMP's ``schedule(dynamic)``):

    counter = new_counter()
    for t in numba.prange(threads):
        while True:
            b = take(counter)
            if b >= n_blocks:
                break
            ...  # block b; the result must not depend on which thread ran it

Which thread runs a block then varies from run to run, so a kernel may use
this only where every block's result is independent of the others and of
the thread (per-ray outputs, per-thread scratch).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def _fetch_add(typingctx, counter, value):
    """counter[0] += value atomically; returns the value before (counter: int64 [1])."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and isinstance(value, types.Integer)):
        return None
    sig = types.int64(counter, value)

    def codegen(context, builder, signature, args):
        arr, v = args
        ary = context.make_array(signature.args[0])(context, builder, arr)
        ptr = cgutils.get_item_pointer(context, builder, signature.args[0], ary, [context.get_constant(types.intp, 0)])
        return builder.atomic_rmw("add", ptr, context.cast(builder, v, signature.args[1], types.int64), "monotonic")

    return sig, codegen


@numba.njit(cache=True)
def new_counter() -> np.ndarray:
    """A counter at 0: int64 [1]."""
    return np.zeros(1, np.int64)


@numba.njit(cache=True, inline="always")
def take(counter: np.ndarray) -> int:
    """The next work item's index (0, 1, 2, ... across all threads, each handed out once)."""
    return _fetch_add(counter, 1)
