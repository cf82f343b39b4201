"""The comparison harness: experiment configs x samplers x seeds -> runs -> tables, images, plots.

::

    from reuse_torch.harness import load_config, run_experiment, write_report

    exp = load_config("configs/example_tiny.yaml")      # validated before anything renders
    summary = run_experiment(exp, "results")             # skips finished runs, records failures
    files = write_report(exp, "results")                 # results/<name>/results.csv, .md, images/, plots/

Modules: :mod:`.config` (the YAML schema, documented with a complete
example), :mod:`.runner` (run ids, tasks, the reference cache, run records),
:mod:`.executors` (local process pool, Dask, serial), :mod:`.report`
(CSV, Markdown, images over seeds, plots, report.json).
"""

from __future__ import annotations

from .config import Experiment, ExecutorSpec, Point, ReferenceSpec, SamplerChoice, load_config
from .report import ReportFiles, write_report
from .runner import RunSpec, RunSummary, Task, TaskResult, execute_task, expand_runs, run_experiment

__all__ = [
    "Experiment", "ExecutorSpec", "Point", "ReferenceSpec", "ReportFiles", "RunSpec", "RunSummary", "SamplerChoice",
    "Task", "TaskResult", "execute_task", "expand_runs", "load_config", "run_experiment", "write_report",
]
