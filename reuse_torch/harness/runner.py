"""Running an experiment: skip finished runs, render (or load) the reference, run the tasks, write each run.

:func:`run_experiment` expands the config into runs (:mod:`.runs`), drops the
finished ones (:mod:`.records`), groups the rest into tasks (:mod:`.tasks`)
and runs them on the config's executor (:mod:`.executors`), writing every run
as it arrives. Ctrl-C stops the executor; what was written stays, and the
next run of the same command resumes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from .config import Experiment
from .records import Reference, is_finished, load_reference, refresh_metrics, write_reference, write_run
from ..io import remove_stale_temp_files
from .runs import RUNS_DIR, expand_runs, reference_path
from .tasks import TaskResult, build_tasks, error_text, execute_task, reference_task


@dataclass
class RunSummary:
    """What :func:`run_experiment` did."""

    experiment: str
    directory: Path
    total: int
    skipped: int
    rendered: int
    failed: int
    reference: Reference | None
    reference_error: str | None
    time_s: float
    failures: list[tuple[str, str]] = field(default_factory=list)  # (run_id, error)


def run_experiment(
    exp: Experiment,
    out_root: str | os.PathLike = "results/local",
    *,
    progress: bool = True,
    on_record: Callable[[dict], None] | None = None,
) -> RunSummary:
    """Run every unfinished run of ``exp`` on its executor; write runs into ``<out_root>/<name>/runs/``.

    ``on_record`` is called with each run record right after it is written
    (an observer, e.g. for tests that interrupt an experiment). Ctrl-C stops
    the executor and raises :class:`KeyboardInterrupt`; what was written stays.
    """
    from tqdm import tqdm

    from .executors import make_executor

    t0 = time.perf_counter()
    out_root = Path(out_root)
    exp_dir = out_root / exp.name
    (exp_dir / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    for d in (exp_dir / RUNS_DIR, reference_path(exp, out_root).parent):
        remove_stale_temp_files(d)  # left by a killed job; a live writer's are kept
    runs = expand_runs(exp)
    by_id = {r.run_id: r for r in runs}
    finished = {r.run_id for r in runs if is_finished(exp_dir, r.run_id)}
    pending = [r for r in runs if r.run_id not in finished]
    reference = load_reference(exp, out_root)
    ref_task = reference_task(exp) if reference is None else None
    tasks = ([ref_task] if ref_task else []) + build_tasks(exp, pending)
    summary = RunSummary(exp.name, exp_dir, len(runs), len(finished), 0, 0, reference, None, 0.0)
    if tasks:
        bar = tqdm(total=len(runs), initial=len(finished), desc=exp.name, unit="run", disable=not progress)
        try:
            with make_executor(exp.executor, len(tasks)) as ex:
                for task, outcome in ex.map_unordered(execute_task, tasks):
                    if isinstance(outcome, BaseException):  # the worker itself failed
                        outcome = [TaskResult(r.run_id, "failed", f"worker: {error_text(outcome)}") for r in task.runs]
                    if task is ref_task:
                        res = outcome[0]
                        if res.status == "ok":
                            summary.reference = write_reference(exp, out_root, res)
                        else:
                            summary.reference_error = res.error
                        continue
                    for res in outcome:
                        rec = write_run(exp, exp_dir, by_id[res.run_id], res, summary.reference)
                        summary.rendered += 1
                        if rec["status"] != "ok":
                            summary.failed += 1
                            summary.failures.append((rec["run_id"], rec["error"]))
                        bar.update(1)
                        if on_record is not None:
                            on_record(rec)
        except InputError as e:  # the executor's (e.g. an unreachable scheduler): locate it in the config
            raise InputError(e.source or exp.source, e.field, e.message) from e
        finally:
            bar.close()
    if summary.reference is not None:
        refresh_metrics(exp, exp_dir, runs, summary.reference)
    summary.time_s = time.perf_counter() - t0
    return summary
