"""reuse_torch: variance analysis and adaptive sampling for indirect light path reuse, on PyTorch (CPU).

See README.md for the set-up, the CLI and the layout of the package.
"""

import numba as _numba

from . import kernel_cache as _kernel_cache

# numba's cache keyed by the package's whole source, before any kernel is decorated (README, Method M13, "kernels
# compiled from other sources"): numba's own key, the kernel's file alone, kept stale code of the files it calls
_kernel_cache.configure_numba(_numba.config)

# numba's default OpenMP layer spins between parallel regions and starves
# torch's own OpenMP pool (torch ops ran 10-20x slower side by side); the
# workqueue layer sleeps instead. Parallel kernels are never nested here.
if _numba.config.THREADING_LAYER == "default":
    _numba.config.THREADING_LAYER = "workqueue"

__version__ = "0.1.0"
