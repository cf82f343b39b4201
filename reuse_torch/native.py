"""Native kernels: small C files compiled on first use and called from numba (README, Method M13).

numba does not vectorise a BVH node's box tests; the disk query's walk, and
the per-ray steps after it, are therefore also written in C with AVX
intrinsics (``reuse/native/disk_walk.c``). Like numba's own cache, the shared library is
built once per source, compiler and CPU, with the system C compiler, into
``$REUSE_TORCH_CACHE`` (default ``$XDG_CACHE_HOME/reuse_torch`` or
``~/.cache/reuse_torch``; a private directory in the temporary directory
if that is not a writable directory of this user's), written atomically
so that concurrent processes never load a half-written file. Compilation uses ``-march=native``: the
library is built on the machine that runs it, as numba's code is.

Every native kernel has a numba twin that gives the same bits; the native one
is used when it builds and ``REUSE_TORCH_NATIVE`` is not ``0`` (then the twin
runs, without a warning). If there is no compiler (``$CC``, else cc, gcc or
clang), or the build fails (a CPU without AVX), :func:`kernel_address`
returns 0 after one warning and the numba twin runs: slower, never different.

numba calls a kernel through :func:`call_kernel`, an intrinsic that takes the
address as a run-time argument, so the numba functions that use it stay cacheable.
:func:`data_address` gives an array's address as ``arr.ctypes.data`` does, without
building the ctypes view, for the per-ray calls; :func:`prefetch` is LLVM's cache
hint, for numba loops that read rows in an order the hardware cannot guess.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .kernel_cache import cache_dir, private_cache_dir

#: where the C sources live
SOURCE_DIR = Path(__file__).parent / "reuse" / "native"
#: IEEE double arithmetic exactly as written: no fused multiply-add (-ffp-contract=off), no -ffast-math,
#: so every result equals its numba twin's; -fno-math-errno lets sqrt compile to one instruction
CFLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")
#: the environment variable that turns the native kernels off (0, off, false, no)
ENV_SWITCH = "REUSE_TORCH_NATIVE"

_libraries: dict[str, ctypes.CDLL | None] = {}  # kept loaded for the life of the process


def native_enabled() -> bool:
    """False if ``REUSE_TORCH_NATIVE`` is 0, off, false or no."""
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "off", "false", "no")


def compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` (split like a shell word list), else the first of cc, gcc, clang on the PATH."""
    if os.environ.get("CC", "").strip():
        return shlex.split(os.environ["CC"])
    found = next((c for c in ("cc", "gcc", "clang") if shutil.which(c)), None)
    return [found] if found else None


@functools.lru_cache(maxsize=None)
def _build_key(cc: tuple[str, ...]) -> str:
    """What the library depends on besides its source: the compiler's version, the flags and the CPU."""
    try:
        version = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    cpu = ""
    try:
        cpu = next((ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), "")
    except OSError:
        pass
    return "\n".join([version, " ".join(CFLAGS), platform.machine(), cpu, sys.platform])


def compile_source(source: Path, cc: list[str] | None = None) -> Path:
    """The shared library of the C file ``source`` in the cache, compiled with :data:`CFLAGS` by ``cc`` (default
    :func:`compiler`) if it is not there yet (atomic; keyed by the source's bytes and the build). RuntimeError if
    there is no compiler or the build fails."""
    cc = cc or compiler()
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc, clang)")
    digest = hashlib.sha256(source.read_bytes() + _build_key(tuple(cc)).encode()).hexdigest()[:16]
    out_dir = private_cache_dir()  # e.g. under a read-only home, a directory of our own in the temporary directory
    if out_dir is None:
        raise RuntimeError(f"no private cache directory to build in ({cache_dir()}, nor one in the temporary directory)")
    out = out_dir / f"{source.stem}-{digest}.so"
    if out.exists():
        return out
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out_dir)
    os.close(fd)
    try:
        run = subprocess.run([*cc, *CFLAGS, str(source), "-o", tmp, "-lm"], capture_output=True, text=True,
                             timeout=300)
        if run.returncode != 0:
            raise RuntimeError(run.stderr.strip()[-2000:] or f"{' '.join(cc)} exited with {run.returncode}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def load_library(name: str) -> ctypes.CDLL | None:
    """The compiled ``reuse/native/<name>.c``, or None (with one warning) if it cannot be built or loaded."""
    if name in _libraries:
        return _libraries[name]
    lib = None
    cc = compiler()
    if cc is None:
        warnings.warn(f"reuse_torch: no C compiler found; the numba twin of {name}.c runs instead (slower, same "
                      "results)", RuntimeWarning, stacklevel=2)
    else:
        try:
            lib = ctypes.CDLL(str(compile_source(SOURCE_DIR / f"{name}.c", cc)))
        except (OSError, RuntimeError, subprocess.SubprocessError) as e:
            warnings.warn(f"reuse_torch: could not build {name}.c with {' '.join(cc)} ({e}); the numba twin runs "
                          "instead (slower, same results)", RuntimeWarning, stacklevel=2)
    _libraries[name] = lib
    return lib


def kernel_address(name: str, symbol: str) -> int:
    """The address of ``symbol`` in ``reuse/native/<name>.c``; 0 if native kernels are off or unavailable."""
    if not native_enabled():
        return 0
    lib = load_library(name)
    if lib is None:
        return 0
    try:
        return int(ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value)
    except AttributeError:
        warnings.warn(f"reuse_torch: {name}.c has no symbol {symbol}; the numba twin runs instead", RuntimeWarning,
                      stacklevel=2)
        return 0


@intrinsic
def call_kernel(typingctx, address, a, b, c):
    """``int64 f(a, b, c)`` for the C function at ``address`` (int64), with a, b, c int64 (pointers)."""
    sig = types.int64(types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        fn = builder.inttoptr(args[0], ir.FunctionType(i64, [i64, i64, i64]).as_pointer())
        return builder.call(fn, args[1:])

    return sig, codegen


@intrinsic
def data_address(typingctx, arr):
    """The address (int64) of the first element of the array ``arr``: ``arr.ctypes.data``, read from the array's
    own structure."""
    if not isinstance(arr, types.Array):
        return None
    sig = types.int64(arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.data, ir.IntType(64))

    return sig, codegen


@intrinsic
def prefetch(typingctx, address):
    """Hint the CPU to fetch the cache line at ``address`` (int64) into every cache level; no other effect.

    ``llvm.prefetch`` (read, locality 3, data). A loop that visits rows in a
    permuted order (the disk query's coherent order, say) calls it for the row
    a few iterations ahead, so that row's cache miss overlaps the current work.
    """
    sig = types.void(types.int64)

    def codegen(context, builder, signature, args):
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = builder.module.declare_intrinsic("llvm.prefetch", [i8p], fnty)  # llvmlite names it for the pointer type
        builder.call(fn, [builder.inttoptr(args[0], i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen


#: bytes of a cache line (x86-64)
CACHE_LINE = 64


@njit(cache=True, inline="always")
def prefetch_lines(address, nbytes):
    """:func:`prefetch` every cache line of the ``nbytes`` bytes at ``address``: a row of three float64 (24 bytes)
    straddles two lines at two rows in eight, which a hint for its first byte alone leaves to miss.

    The hints go to ``address`` + k lines for k = 0 .. while k lines < ``nbytes``, then to the last byte: together
    they meet every line the bytes lie in (a row within fewer lines is hinted twice at one line, which costs
    nothing), and their number depends on ``nbytes`` alone. A loop over the lines the row meets ran once or twice by
    where the row lay, and the branch predictor missed its end about once a row (README, Method M13, "hints in a
    fixed number").
    """
    prefetch(address)
    k = CACHE_LINE
    while k < nbytes:
        prefetch(address + k)
        k += CACHE_LINE
    prefetch(address + nbytes - 1)


@njit(cache=True, inline="always")
def prefetch_row(a, r, nbytes=-1):
    """:func:`prefetch_lines` of row r of the array ``a``: its first ``nbytes`` bytes, by default the whole row
    (``a.strides[0]`` bytes: one element of a 1-d array, a row of a C-contiguous 2-d one)."""
    prefetch_lines(data_address(a) + r * a.strides[0], a.strides[0] if nbytes < 0 else nbytes)
