"""Plan a catalogue on a Dask cluster: one task per part, written as it comes back.

The client (this process) owns the output directory: it skips the parts whose earlier
output carries the same input hash, hands each free worker thread one part (pinned to that
worker, carrying its files: the scheduler never holds the whole catalogue, and a worker
holds only what it is planning, so its death is charged to those parts alone and each is
planned once more elsewhere, then reported), writes each result into ``DIR/<part>/``
through :func:`stack.jobs.outdir.staged_output` as `spraystack plan` would, and rewrites the
summary after every part, so an interrupted batch leaves a summary of what finished and a
re-run plans only the rest.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import CancelledError
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from stack.errors import ConfigError
from stack.jobs.batch.summary import Row, drop_thumbnail, write_summary, write_thumbnail
from stack.jobs.batch.task import CarriedFile, PartOutcome, PartTask, plan_part
from stack.jobs.limits import MIN_IN_TOLERANCE_PERCENT
from stack.jobs.outdir import OUTPUTS, check_output_directory, staged_output
from stack.scenario.catalogue import Catalogue, CataloguePart, file_sha256, spray_stack_version

#: a worker that dies while planning a part: the part is planned once more, then reported
RETRIES_AFTER_A_DEAD_WORKER = 1
#: how often the client looks for lost workers and new ones (s), and for finished parts
POLL_S = 1.0
WAKE_S = 0.05


@dataclass(frozen=True)
class BatchOptions:
    place: bool = False  # search each part's base pose (`spraystack place`) before planning
    min_in_tolerance: float = MIN_IN_TOLERANCE_PERCENT  # % of the gauge points; below: a warning
    strict: bool = False  # a plan with warnings is a failed part
    force: bool = False  # plan again even where an earlier output has the same inputs

    def hashed(self) -> dict:
        """The options that change a part's output (part of its input hash)."""
        return {
            "place": self.place,
            "min_in_tolerance": self.min_in_tolerance,
            "strict": self.strict,
        }


@dataclass
class BatchResult:
    out: Path
    rows: list[Row]
    summary: dict  # what summary.json holds
    interrupted: bool = False

    @property
    def failed(self) -> list[Row]:
        return [r for r in self.rows if r.status == "failed"]


def earlier_output(out: Path, part: CataloguePart, sha: str) -> dict | None:
    """The part's report.json from an earlier run with the same input hash, or None."""
    import json

    folder = out / part.name
    report = folder / "report.json"
    if not report.is_file() or not (folder / "trajectory.npz").is_file():
        return None
    try:
        doc = json.loads(report.read_text())
    except (OSError, ValueError):
        return None
    batch = doc.get("batch") if isinstance(doc, dict) else None
    return doc if isinstance(batch, dict) and batch.get("input_sha256") == sha else None


@contextmanager
def _locked(out: Path):
    """One batch at a time writes ``out`` (a second one is refused, not interleaved)."""
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(
                f"--out {out}: another spraystack batch is writing there; wait for it"
            ) from None
        yield
    finally:
        os.close(fd)


def part_task(part: CataloguePart, sha: str, options: BatchOptions) -> tuple[PartTask, dict]:
    """What travels for ``part``: the task and the bytes of the files it reads."""
    files = tuple(CarriedFile(path, file_sha256(path)) for path in part.files)
    payloads = {f.path: Path(f.path).read_bytes() for f in files}
    task = PartTask(
        part.name,
        part.label,
        part.cell,
        files,
        sha,
        options.place,
        options.min_in_tolerance,
        options.strict,
    )
    return task, payloads


def write_part(out: Path, outcome: PartOutcome) -> None:
    """A planned part's files into ``out/<part>/``, whole or not at all, and its
    thumbnail."""
    with staged_output(out / outcome.name, "plan") as tmp:
        for name, data in outcome.files.items():
            if "/" in name or name.startswith(".") or name not in OUTPUTS["plan"][1]:
                raise ConfigError(f"{outcome.name}: the worker sent an unexpected file {name!r}")
            (tmp / name).write_bytes(data)
    write_thumbnail(out, outcome.name, outcome.thumbnail)


def _drop_stale(out: Path, name: str) -> None:
    """A part that failed now: its folder from an earlier run (other inputs) goes, so no
    old trajectory stands beside a failed row."""
    folder = out / name
    if folder.is_dir():
        check_output_directory(folder, "plan")  # ours, or refused (never a user's folder)
        shutil.rmtree(folder)
    drop_thumbnail(out, name)


def run_batch(
    catalogue: Catalogue,
    out: str | Path,
    cluster,
    options: BatchOptions = BatchOptions(),
    progress: Callable[[dict], None] | None = None,
) -> BatchResult:
    """Plan every part of ``catalogue`` on ``cluster`` (:func:`stack.jobs.batch.connect`)
    into ``out``. ``progress(state)`` is called whenever a part starts or ends. Ctrl-C
    cancels the running parts, writes the summary of what finished and re-raises."""
    out = check_output_directory(out, "batch")
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out):
        return _run(catalogue, out, cluster, options, progress or (lambda state: None))


def _run(catalogue, out: Path, cluster, options: BatchOptions, progress) -> BatchResult:
    import dask
    from distributed import as_completed

    started = time.time()
    rows = {p.name: Row(p.name, p.scenario.workpiece.mesh) for p in catalogue.parts}
    hashes = {p.name: p.input_sha256(options.hashed()) for p in catalogue.parts}
    todo: list[CataloguePart] = []
    for part in catalogue.parts:
        doc = None if options.force else earlier_output(out, part, hashes[part.name])
        if doc is not None:
            rows[part.name].take_report(doc).reused = True
        else:
            todo.append(part)
    head = {
        "catalogue": str(catalogue.path),
        "catalogue_name": catalogue.name,
        "template": catalogue.template_label,
        "spray_stack": spray_stack_version(),
        "options": {**options.hashed(), "force": options.force},
        "cluster": cluster.to_dict(),
        "started": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
    }

    def summary(finished: bool, interrupted: bool = False) -> dict:
        doc = {
            **head,
            "finished": finished,
            "interrupted": interrupted,
            "wall_s": round(time.time() - started, 3),
        }
        return write_summary(out, doc, list(rows.values()))

    summary(finished=False)
    state = {"total": len(rows), "reused": len(rows) - len(todo), "done": 0, "failed": 0}
    state.update(running=0, queued=len(todo), started=time.perf_counter(), to_plan=len(todo))
    parts = {p.name: p for p in todo}
    pending = [p.name for p in reversed(todo)]  # popped from the end: catalogue order
    running: dict = {}  # future -> (part, the worker it is pinned to)
    deaths: dict[str, list[str]] = {}  # part -> the workers that died planning it
    client = cluster.client

    def submit(name: str, worker: str) -> None:
        task, payloads = part_task(parts[name], hashes[name], options)
        tries = len(deaths.get(name, ()))
        future = client.submit(
            plan_part, task, payloads, key=f"plan-{name}-{task.input_sha256[:12]}-{tries}",
            workers=[worker], allow_other_workers=False, pure=False,
        )  # fmt: skip
        running[future] = (name, worker)
        queue.add(future)

    def finish(name: str, outcome: PartOutcome) -> None:
        row = rows[name]
        if outcome.status == "planned":
            write_part(out, outcome)
            row.take_report(outcome.report)
        else:
            _drop_stale(out, name)
            row.status, row.reason = "failed", outcome.reason
            row.plan_seconds, row.worker = round(outcome.seconds, 3), outcome.worker
            row.input_sha256 = hashes[name]
            state["failed"] += 1
        state["done"] += 1
        summary(finished=False)

    def died(name: str, worker: str) -> None:
        """The worker planning ``name`` is gone: plan it once more elsewhere, then report."""
        deaths.setdefault(name, []).append(worker)
        if len(deaths[name]) <= RETRIES_AFTER_A_DEAD_WORKER:
            pending.append(name)  # next out
            return
        tries = len(deaths[name])
        finish(name, PartOutcome(name, "failed", worker=worker, reason=(
            f"the worker planning it died on each of {tries} tries (killed, or over its "
            f"memory limit: see --memory-limit); the last was {worker}")))  # fmt: skip

    def dispatch() -> None:
        """Hand a part to each free thread: a worker only ever holds parts it is planning,
        so a worker's death is charged to those parts alone."""
        workers = client.nthreads()
        for future, (name, worker) in list(running.items()):
            if worker not in workers:  # died (or left): its task cannot run anywhere else
                del running[future]
                future.cancel()
                died(name, worker)
        busy = Counter(worker for _, worker in running.values())
        for worker, threads in workers.items():
            while pending and busy[worker] < threads:
                submit(pending.pop(), worker)
                busy[worker] += 1
        state["running"], state["queued"] = len(running), len(pending)
        progress(state)

    settings = {"distributed.admin.large-graph-warning-threshold": "1GB"}  # parts carry files
    queue = as_completed(loop=client.loop)
    try:
        with dask.config.set(settings):
            dispatch()
            looked = time.monotonic()
            while running or pending:
                if not queue.has_ready():
                    time.sleep(WAKE_S)
                    if time.monotonic() - looked > POLL_S:  # lost workers, new ones
                        dispatch()
                        looked = time.monotonic()
                    continue
                came = []
                for future in queue.next_batch(block=False):
                    if future in running:  # else cancelled: its worker was lost
                        name, worker = running.pop(future)
                        came.append((name, worker, _outcome(future, name)))
                for name, worker, outcome in came:
                    if outcome is None:
                        died(name, worker)
                dispatch()  # the freed threads get their next part before the writing
                looked = time.monotonic()
                for name, _, outcome in came:
                    if outcome is not None:
                        finish(name, outcome)
                progress(state)
    except KeyboardInterrupt:
        for future, (name, _) in list(running.items()):
            if future.status == "finished" and rows[name].status == "queued":
                finish(name, future.result())  # done before the interrupt: keep it
        client.cancel(list(running), force=True)
        for name, row in rows.items():
            if row.status != "queued":
                continue
            doc = earlier_output(out, parts[name], hashes[name])  # written as Ctrl-C came
            if doc is not None:
                row.take_report(doc)
            else:
                row.status, row.reason = "cancelled", "interrupted (Ctrl-C) before it finished"
        doc = summary(finished=False, interrupted=True)
        raise BatchInterrupted(BatchResult(out, list(rows.values()), doc, True)) from None
    doc = summary(finished=True)
    return BatchResult(out, list(rows.values()), doc)


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C during a batch; ``result`` is the summary as written."""

    def __init__(self, result: BatchResult):
        super().__init__("interrupted")
        self.result = result


def _outcome(future, name: str) -> PartOutcome | None:
    """The part's outcome; a failed one when the task could not run at all; None when its
    worker died under it (the scheduler's KilledWorker, or the task lost with it)."""
    from distributed import KilledWorker

    try:
        return future.result()
    except (KilledWorker, CancelledError):
        return None
    except Exception as exc:  # could not run there at all (unpicklable, missing package)
        text = " ".join(f"{type(exc).__name__}: {exc}".split())
        return PartOutcome(name, "failed", reason=f"could not run on the worker: {text}")
    finally:
        future.release()


def print_progress_line(stream=None) -> Callable[[dict], None]:
    """One line for the whole batch: done / failed / running / queued and the ETA from the
    parts' rate so far; redrawn in place on a terminal, one line per change in a log."""
    stream = stream or sys.stderr
    tty = stream.isatty()
    last = [""]

    def show(state: dict) -> None:
        elapsed = time.perf_counter() - state["started"]
        done, total = state["done"], state["to_plan"]
        eta = ""
        if 0 < done < total:
            eta = f", ETA {_duration(elapsed / done * (total - done))}"
        text = (
            f"batch: {done + state['reused']}/{state['total']} parts done "
            f"({state['failed']} failed{_reused(state)}), {state['running']} running, "
            f"{state['queued']} queued, {_duration(elapsed)}{eta}"
        )
        if text == last[0]:
            return
        last[0] = text
        if tty:
            stream.write("\r\x1b[2K" + text)
            if done == total:
                stream.write("\n")
        else:
            stream.write(text + "\n")
        stream.flush()

    return show


def _reused(state) -> str:
    return f", {state['reused']} from an earlier run" if state["reused"] else ""


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"
