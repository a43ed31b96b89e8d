"""Where a batch runs: a Dask client of a LocalCluster on this machine (the default) or of
a scheduler given by address. Everything after :func:`connect` is the same for both.

The LocalCluster: one single-threaded worker process per core (``workers``), each under a
nanny that restarts it when it dies or outgrows its memory limit; every endpoint (scheduler,
nannies, workers, dashboards) on 127.0.0.1. Which part runs where, and what happens
when a worker dies, is the client's (stack.jobs.batch.run), the same on either cluster.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

from stack.errors import ConfigError

#: Dask settings for the LocalCluster's workers (the nannies hand them on): planning holds
#: the GIL in numpy/Drake and allocates and frees large arrays all the time, so
#: - the statistical profiler (every worker thread's stack sampled each 10 ms) costs it
#:   real time, and
#: - Dask's MALLOC_TRIM_THRESHOLD_=65536 (glibc hands freed memory back to the system
#:   at once, so the nanny sees what a worker really holds) makes every part 20-25 %
#:   slower in CPU (bench_batch: hood 7.3 s instead of 6.0 s on one worker); glibc's own
#:   adaptive threshold is kept instead. The memory limit still holds: the nanny measures
#:   resident memory, freed-but-kept pages included, so it errs on the safe side.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}
#: The local cluster's worker processes are forked from one forkserver that imported Dask's
#: worker and the planner once (stack.jobs.batch.worker_imports): N workers start with the
#: ~2 s of imports paid once instead of N times, and the CLI starts the forkserver before it
#: reads the catalogue, so those imports run meanwhile on the other core.
WORKER_TEMPLATE = ("stack.jobs.batch.worker_imports",)
#: What Dask's nanny sets in a spawned worker's environment (its ``pre-spawn-environ``,
#: less MALLOC_TRIM_THRESHOLD_): a forked worker has the forkserver's environment, so the
#: forkserver starts with these. One BLAS thread per worker: the workers are the parallelism.
WORKER_ENVIRON = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
#: Dask's processes wake often for book-keeping: the event-loop tick every 20 ms, the memory
#: monitors of worker and nanny every 100 ms, the system monitor every 500 ms. On a worker
#: each wake takes the GIL from the plan: with these four slower, the nine parts of
#: bench_batch took ~12 % less plan time (lower in 4 of 4 interleaved pairs). A memory
#: limit is then enforced within a second instead of 0.1 s.
QUIET_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.memory-monitor-interval": "1s",
}
#: where there is no forkserver (Windows) the workers are spawned, each importing for itself
FORKSERVER = "forkserver" in multiprocessing.get_all_start_methods()
LOCAL_CLUSTER_CONFIG = {
    **WORKER_CONFIG,
    **QUIET_CONFIG,
    "distributed.worker.multiprocessing-method": "forkserver" if FORKSERVER else "spawn",
}
DASHBOARD = "127.0.0.1:8787"  # Dask's usual port; another free one if it is taken


@dataclass(frozen=True)
class Cluster:
    client: object  # distributed.Client
    scheduler: str
    dashboard: str | None
    local: bool
    workers: int
    memory_limit_bytes: int | None  # per worker (the smallest), None: no limit

    def threads(self) -> int:
        """Tasks the cluster runs at once now (workers may come and go)."""
        return max(1, sum(self.client.nthreads().values()))

    def to_dict(self) -> dict:
        return {
            "scheduler": self.scheduler,
            "dashboard": self.dashboard,
            "local": self.local,
            "workers": self.workers,
            "memory_limit_bytes": self.memory_limit_bytes,
        }


def _memory_limit(text: str | None):
    """``--memory-limit`` as Dask takes it ("auto": the machine's memory shared out)."""
    if text in (None, "auto"):
        return "auto"
    from dask.utils import parse_bytes

    try:
        value = parse_bytes(text)
    except (ValueError, TypeError):
        raise ConfigError(
            f"--memory-limit {text}: give a size such as 4GB or 800MiB, or auto"
        ) from None
    if value <= 0:
        raise ConfigError(f"--memory-limit {text}: must be more than 0")
    return value


@contextmanager
def _sigint_ignored():
    """Processes started in here ignore Ctrl-C (an ignored signal stays ignored in a child):
    the batch cancels their tasks and stops them itself, rather than each worker dying of
    the terminal's SIGINT with a traceback of its own."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to protect
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def start_worker_template() -> None:
    """Start the forkserver the local cluster's workers are forked from, unless it runs
    already, and return at once: it imports in the background. A variable of
    :data:`WORKER_ENVIRON` the user has set keeps the user's value."""
    if not FORKSERVER:
        return
    from multiprocessing import forkserver

    multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_TEMPLATE))
    unset = [k for k in WORKER_ENVIRON if k not in os.environ]
    os.environ.update({k: WORKER_ENVIRON[k] for k in unset})
    try:
        with _sigint_ignored():  # ignored in the forkserver, and so in every worker
            forkserver.ensure_running()
    finally:
        for k in unset:
            os.environ.pop(k, None)


def _describe(client, scheduler: str, dashboard: str | None, local: bool) -> Cluster:
    info = client.scheduler_info()
    workers = info.get("workers", {})
    limits = [w.get("memory_limit") for w in workers.values() if w.get("memory_limit")]
    return Cluster(client, scheduler, dashboard, local, len(workers), min(limits, default=None))


@contextmanager
def connect(
    scheduler: str | None = None,
    workers: int | None = None,
    memory_limit: str | None = None,
    wait_s: float = 60.0,
):
    """Yield a :class:`Cluster`: a new LocalCluster (closed on exit), or a client of the
    scheduler at ``scheduler`` (only the client is closed)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None or memory_limit is not None:
            raise ConfigError(
                "--workers and --memory-limit size the local cluster; a --scheduler's cluster "
                "has its own workers"
            )
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            try:
                client.wait_for_workers(1, timeout=wait_s)
            except TimeoutError:
                raise ConfigError(
                    f"--scheduler {scheduler}: no worker joined within {wait_s:g} s"
                ) from None
            _check_workers(client, scheduler)
            yield _describe(client, scheduler, client.dashboard_link, local=False)
        finally:
            client.close()
        return

    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"--workers {n}: at least 1")
    limit = _memory_limit(memory_limit)
    start_worker_template()
    with _sigint_ignored(), warnings.catch_warnings(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        warnings.simplefilter("ignore")  # "port 8787 is in use": the address is printed
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=DASHBOARD,
            worker_dashboard_address=None,  # no Bokeh per worker: the scheduler's shows them
            memory_limit=limit,
            silence_logs=logging.ERROR,
        )
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield _describe(client, cluster.scheduler_address, cluster.dashboard_link, True)
        finally:
            client.close()
    finally:
        cluster.close()


def _check_workers(client, scheduler: str) -> None:
    """The workers must plan with the spray-stack this client hashes inputs for."""
    from stack.scenario.catalogue import spray_stack_version

    mine = spray_stack_version()
    try:
        theirs = client.run(_version)
    except Exception as exc:  # the worker cannot even import the package
        raise ConfigError(
            f"--scheduler {scheduler}: the workers cannot run spray-stack ({exc}); install "
            "the same spray-stack on them"
        ) from None
    other = {w: v for w, v in theirs.items() if v != mine}
    if other:
        w, v = next(iter(other.items()))
        raise ConfigError(
            f"--scheduler {scheduler}: worker {w} runs spray-stack {v}, this machine {mine}; "
            "install the same version on both"
        )


def _version() -> str:
    from stack.scenario.catalogue import spray_stack_version

    return spray_stack_version()
