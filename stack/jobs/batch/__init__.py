"""`spraystack batch`: a part catalogue planned on Dask, one task per part.

:func:`connect` gives the cluster (a LocalCluster on 127.0.0.1 by default, or a scheduler
by address), :func:`run_batch` plans :func:`stack.scenario.catalogue.load_catalogue`'s
parts on it into one output directory (docs/batch.md).
"""

from stack.jobs.batch.cluster import Cluster, connect
from stack.jobs.batch.run import (
    BatchInterrupted,
    BatchOptions,
    BatchResult,
    print_progress_line,
    run_batch,
)
from stack.jobs.batch.task import PartOutcome, PartTask, plan_part

__all__ = [
    "BatchInterrupted",
    "BatchOptions",
    "BatchResult",
    "Cluster",
    "PartOutcome",
    "PartTask",
    "connect",
    "plan_part",
    "print_progress_line",
    "run_batch",
]
