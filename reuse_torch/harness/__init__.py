"""The comparison harness: experiment configs x samplers x seeds -> runs -> tables, images, plots.

::

    from reuse_torch.harness import load_config, run_experiment, write_report

    exp = load_config("configs/example_tiny.yaml")      # validated before anything renders
    summary = run_experiment(exp, "results/local")       # skips finished runs, records failures
    files = write_report(exp, "results/local")           # results/local/<name>/: results.csv, .md, images/, plots/

Modules, one concept each: :mod:`.config` (the YAML schema, documented with a
complete example), :mod:`.runs` (runs and their stable ids), :mod:`.tasks`
(the plain-data work units and the pure task function), :mod:`.records` (run
records, the reference cache, metrics), :mod:`.executors` (local process pool,
Dask, serial), :mod:`.runner` (running an experiment, resumable),
:mod:`.report` (CSV, Markdown, images over seeds, plots, report.json),
:mod:`.page` (the interactive index.html of a results folder), :mod:`.rebuild`
(a folder's report again from its records), :mod:`.compare`
(the same page and metrics for any EXRs against a reference).
"""

from __future__ import annotations

from .config import Experiment, ExecutorSpec, Point, ReferenceSpec, load_config
from .report import ReportFiles, write_report
from .runner import RunSummary, run_experiment
from .runs import RunSpec, expand_runs
from .tasks import Task, TaskResult, execute_task

__all__ = [
    "Experiment", "ExecutorSpec", "Point", "ReferenceSpec", "ReportFiles", "RunSpec", "RunSummary", "Task",
    "TaskResult", "execute_task", "expand_runs", "load_config", "run_experiment", "write_report",
]
