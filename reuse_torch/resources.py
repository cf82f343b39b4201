"""Bounded work: estimate what a render or an experiment needs before starting, and refuse the impossible.

Methods estimate their peak memory and the rays they trace from their
parameters and the pixel count
(:meth:`~reuse_torch.integrators.base.Method.estimate_memory`,
:meth:`~reuse_torch.integrators.base.Method.estimate_rays`); the CLI
and the config loader compare it with the memory available and refuse, in
one line that says what would be needed, unless told to go ahead (``--yes``).
The same goes for work: a render of more than MAX_RAYS rays is refused.
The estimates are deliberately coarse (within ~2x): their job is to stop a
240 GB allocation before it starts, not to budget the last megabyte.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InputError

#: refuse a job whose estimate exceeds this fraction of the available memory
MEMORY_FRACTION = 0.9
#: refuse a render that traces more rays than this (hours of work at a few M rays/s per core)
MAX_RAYS = 2e10


def available_memory() -> int:
    """Bytes of memory available to a new job (Linux MemAvailable; else physical memory)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62  # unknown: do not refuse


def gigabytes(n: float) -> str:
    return f"{n / 2**30:.1f} GB" if n >= 2**28 else f"{n / 2**20:.0f} MB"


def check_work(rays: float, what: str, source: str | Path | None, field: str | None, allow: bool = False) -> None:
    """:class:`InputError` if a render would trace more than MAX_RAYS rays (0: unknown, never refused)."""
    if rays > MAX_RAYS and not allow:
        raise InputError(source, field, f"{what} traces about {rays:.2g} rays, above the limit of {MAX_RAYS:.0e} "
                                        "(hours of work on this machine); lower the resolution or rates, "
                                        "or pass --yes to go ahead")


def check_memory(need: int, what: str, source: str | Path | None, field: str | None, allow: bool = False,
                 workers: int = 1) -> None:
    """:class:`InputError` if ``need`` bytes (per worker, ``workers`` at once) exceed the available memory."""
    have = available_memory()
    total = need * max(1, workers)
    if total > MEMORY_FRACTION * have and not allow:
        per = f" ({workers} workers x {gigabytes(need)})" if workers > 1 else ""
        raise InputError(source, field, f"{what} needs about {gigabytes(total)} of memory{per}, "
                                        f"{gigabytes(have)} is available; lower the resolution or rates, "
                                        "or pass --yes to try anyway")


def set_threads(n: int | None) -> None:
    """Use ``n`` compute threads (Embree tracing, numba, torch); None: all cores. At most 4x the cores."""
    if n is None:
        return
    cores = os.cpu_count() or 1
    if not 1 <= n <= 4 * cores:
        raise InputError(None, "--threads", f"must be in [1, {4 * cores}] (4 x the {cores} cores), got {n}")
    import numba
    import torch

    os.environ["REUSE_TORCH_TRACE_THREADS"] = str(n)
    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
