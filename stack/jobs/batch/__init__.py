"""`spraystack batch`: a part catalogue planned on Dask, one task per part.

:func:`connect` gives the cluster (a LocalCluster on 127.0.0.1 by default, or a scheduler
by address), :func:`run_batch` plans :func:`stack.scenario.catalogue.load_catalogue`'s
parts on it into one output directory (docs/batch.md).

The names below are imported on first use: ``stack.jobs.batch.cluster`` is light, so the
CLI can start the local cluster's worker template (:func:`start_worker_template`) before
it pays for the catalogue's imports.
"""

from importlib import import_module

_WHERE = {
    "Cluster": "cluster",
    "connect": "cluster",
    "start_worker_template": "cluster",
    "BatchInterrupted": "run",
    "BatchOptions": "run",
    "BatchResult": "run",
    "print_progress_line": "run",
    "run_batch": "run",
    "PartOutcome": "task",
    "PartTask": "task",
    "plan_part": "task",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(import_module(f"stack.jobs.batch.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'stack.jobs.batch' has no attribute {name!r}")
