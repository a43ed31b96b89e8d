"""Imported once by the forkserver the local cluster's workers are forked from
(:func:`stack.jobs.batch.cluster.start_worker_template`): Dask's worker and everything a
plan imports, so every worker starts with them loaded instead of importing them itself."""

import distributed.nanny  # noqa: F401
import distributed.worker  # noqa: F401

from stack.jobs.batch.task import import_planner

import_planner()
