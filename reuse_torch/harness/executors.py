"""Executors: where the tasks of an experiment run.

All of them call the same pure task function
(:func:`~reuse_torch.harness.runner.execute_task`) on the same plain-data
tasks, and every worker computes single-threaded (torch, numba and the
Embree tracer: one thread each), so a run's numbers do not depend on the
executor or on which worker ran it. Parallelism comes from running tasks
side by side.

- ``local`` (default): a :class:`concurrent.futures.ProcessPoolExecutor`
  of ``workers`` processes (``spawn``: no forked torch/OpenMP state).
- ``dask``: Dask distributed. Without an address, a ``LocalCluster`` of
  ``workers`` single-threaded worker processes on this machine; with
  ``address: tcp://host:8786``, any running scheduler (workers need
  reuse_torch installed and the scene files at the same paths). On a SLURM
  cluster, start the scheduler and workers with dask-jobqueue
  (``SLURMCluster(...).scale(n)``) and give its ``scheduler_address``.
- ``serial``: in this process, one task after the other (debugging).

Each executor is a context manager with
``map_unordered(fn, items) -> iterator of (item, result or exception)``,
yielding as tasks finish; leaving the ``with`` block early (Ctrl-C, an
exception) cancels what has not started and stops the workers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from ..errors import InputError
from .config import ExecutorSpec

THREAD_ENV = "REUSE_TORCH_TRACE_THREADS"


def single_thread_settings() -> None:
    """One compute thread for torch, numba and the tracer in this process (worker initialiser)."""
    import numba
    import torch

    os.environ[THREAD_ENV] = "1"
    torch.set_num_threads(1)
    numba.set_num_threads(1)


def _init_local_worker(parent: int) -> None:
    # Ctrl-C reaches the whole process group: the client handles it and stops the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(parent)
    single_thread_settings()


def exit_with_parent(parent: int, poll_s: float = 0.5) -> None:
    """End this worker process as soon as its parent is gone (killed with SIGKILL, say).

    A daemon thread polls the parent's pid: an orphan is re-parented, so its
    ``getppid()`` changes. ``parent`` comes from the parent itself (it may
    already be gone when the worker starts). Without this, a killed
    ``reuse-torch run`` would leave its pool workers (and the resource
    tracker, which waits for their pipes to close) running forever.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """:func:`single_thread_settings` for the duration of a block, then restore this process's settings."""
    import numba
    import torch

    old = (os.environ.get(THREAD_ENV), torch.get_num_threads(), numba.get_num_threads())
    single_thread_settings()
    try:
        yield
    finally:
        if old[0] is None:
            os.environ.pop(THREAD_ENV, None)
        else:
            os.environ[THREAD_ENV] = old[0]
        torch.set_num_threads(old[1])
        numba.set_num_threads(old[2])


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this process for the block: processes started in it inherit the ignored disposition.

    Ctrl-C reaches the terminal's whole process group; a worker must leave it to
    the client (which stops the pool and reports one line), also in the seconds
    before its own initializer runs.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class SerialExecutor:
    """Tasks in this process, in order (single-threaded like the workers)."""

    def __enter__(self) -> "SerialExecutor":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def map_unordered(self, fn: Callable, items: Iterable) -> Iterator[tuple[Any, Any]]:
        for item in items:
            with single_threaded():
                try:
                    result = fn(item)
                except Exception as e:  # noqa: BLE001  (reported to the caller as the outcome)
                    result = e
            yield item, result


class LocalExecutor:
    """A process pool of ``workers`` single-threaded processes."""

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> "LocalExecutor":
        self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_init_local_worker, initargs=(os.getpid(),))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if exc_type is None:
            pool.shutdown(wait=True)
            return
        # interrupted: drop queued tasks and stop the workers this pool started
        procs = list((getattr(pool, "_processes", None) or {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)
        # the manager thread now sees the workers gone and closes the pool's queues: their semaphores are
        # released instead of reported as leaked by the resource tracker at exit. Wait for it here: left
        # running, it closes its wake-up pipe while concurrent.futures' exit hook writes to that pipe
        # (Python 3.11's _ThreadWakeup takes no lock), and the exit prints an OSError traceback
        if manager is not None:
            manager.join(timeout=30)
        pool.shutdown(wait=True)

    def map_unordered(self, fn: Callable, items: Iterable) -> Iterator[tuple[Any, Any]]:
        assert self._pool is not None, "use LocalExecutor as a context manager"
        with _sigint_ignored():  # workers start (on submit) with Ctrl-C ignored, even while still importing
            futures = {self._pool.submit(fn, item): item for item in items}
        order = {f: i for i, f in enumerate(futures)}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=order.__getitem__):
                exc = f.exception()
                yield futures[f], (exc if exc is not None else f.result())


class DaskExecutor:
    """Dask distributed: a ``LocalCluster`` of ``workers`` processes, or the scheduler at ``address``."""

    def __init__(self, workers: int, address: str | None = None):
        self.workers = max(1, int(workers))
        self.address = address
        self._client = None
        self._cluster = None

    def __enter__(self) -> "DaskExecutor":
        import logging

        try:
            from distributed import Client, LocalCluster
        except ImportError as e:
            raise InputError(None, "executor.type", f"type dask needs Dask: pip install 'dask[distributed]' ({e})") from e
        if self.address is None:
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(self.address, timeout="30s")
            except (OSError, TimeoutError) as e:
                raise InputError(None, "executor.address",
                                 f"cannot connect to the Dask scheduler at {self.address}: {e}") from e
        self._client.register_plugin(SingleThreadPlugin(), name="reuse-torch-single-thread")
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        client, cluster, self._client, self._cluster = self._client, self._cluster, None, None
        with contextlib.suppress(Exception):
            if client is not None:
                client.close()
        with contextlib.suppress(Exception):
            if cluster is not None:
                cluster.close()

    def map_unordered(self, fn: Callable, items: Iterable) -> Iterator[tuple[Any, Any]]:
        from distributed import as_completed

        assert self._client is not None, "use DaskExecutor as a context manager"
        items = list(items)
        futures = [self._client.submit(fn, item, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in as_completed(futures):
                item = items[index[f.key]]
                if f.status == "error":
                    yield item, f.exception()
                else:
                    yield item, f.result()
        finally:
            self._client.cancel([f for f in futures if not f.done()])


def _dask_plugin_base():
    try:
        from distributed import WorkerPlugin
    except ImportError:  # dask not installed: only the local executors are available
        return object
    return WorkerPlugin


class SingleThreadPlugin(_dask_plugin_base()):
    """Dask worker plugin: :func:`single_thread_settings` on every worker, present and future."""

    name = "reuse-torch-single-thread"

    def setup(self, worker) -> None:
        single_thread_settings()


def make_executor(spec: ExecutorSpec, tasks: int | None = None):
    """The executor ``spec`` describes; a local pool is no larger than the number of tasks."""
    if spec.type == "serial":
        return SerialExecutor()
    if spec.type == "local":
        return LocalExecutor(min(spec.workers, tasks) if tasks else spec.workers)
    if spec.type == "dask":
        return DaskExecutor(spec.workers, spec.address)
    raise ValueError(f"unknown executor type {spec.type!r}")
