"""`spraystack batch CATALOGUE.yaml --out DIR`: plan every part of a catalogue on Dask."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from stack.cli.common import MIN_IN_TOLERANCE_PERCENT, add_min_in_tolerance

    p.add_argument("catalogue", type=Path, help="catalogue YAML (a cell template and parts)")
    p.add_argument("--out", type=Path, default=Path("out/batch"), help="output directory")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786) instead of a local cluster",
    )
    p.add_argument(
        "--workers", type=int, help="local cluster: worker processes (default: one per core)"
    )
    p.add_argument(
        "--memory-limit",
        metavar="SIZE",
        help="local cluster: memory per worker, e.g. 4GB (default auto: the machine's shared "
        "out); a worker above it is restarted and its part tried once more",
    )
    p.add_argument("--place", action="store_true", help="search each part's robot base pose first")
    p.add_argument(
        "--force", action="store_true", help="plan every part again, even those already done"
    )
    add_min_in_tolerance(p, f"as for `spraystack plan` (default {MIN_IN_TOLERANCE_PERCENT:g})")
    p.add_argument("--strict", action="store_true", help="a plan with warnings is a failed part")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout")


def run(args: argparse.Namespace) -> int:
    from stack.cli.common import interrupt_is_interrupt

    with interrupt_is_interrupt():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from stack.jobs.batch.cluster import start_worker_template

    if args.scheduler is None:
        start_worker_template()  # its imports run while the catalogue is read

    from stack.jobs.batch import BatchInterrupted, BatchOptions, connect, run_batch
    from stack.jobs.batch.run import print_progress_line
    from stack.jobs.outdir import check_output_directory
    from stack.scenario.catalogue import load_catalogue

    catalogue = load_catalogue(args.catalogue)
    check_output_directory(args.out, "batch")  # before the cluster: a bad --out costs nothing
    options = BatchOptions(args.place, args.min_in_tolerance, args.strict, args.force)
    with connect(args.scheduler, args.workers, args.memory_limit) as cluster:
        where = "local cluster" if cluster.local else "cluster"
        limit = cluster.memory_limit_bytes
        memory = f", {limit / 2**30:.1f} GiB each" if limit else ""
        n, w = len(catalogue.parts), cluster.workers
        print(
            f"spraystack batch: {n} part{'s' * (n != 1)} on a {where} of {w} "
            f"worker{'s' * (w != 1)}{memory} at {cluster.scheduler}; "
            f"dashboard {cluster.dashboard or 'none'}",
            file=sys.stderr,
            flush=True,
        )
        try:
            result = run_batch(
                catalogue,
                args.out,
                cluster,
                options,
                progress=None if args.json else print_progress_line(),
            )
        except BatchInterrupted as stop:
            done = [r.part for r in stop.result.rows if r.status in ("planned", "failed")]
            print(
                f"\nspraystack batch: {len(done)} of {len(stop.result.rows)} parts finished "
                f"before the interrupt; summary in {stop.result.out}/summary.csv; the same "
                "command plans the rest",
                file=sys.stderr,
            )
            raise KeyboardInterrupt from None
    if args.json:
        print(json.dumps(result.summary))
    else:
        print_table(result)
    for row in result.failed:
        print(f"spraystack batch: {row.part} failed: {row.reason}", file=sys.stderr)
    return 1 if result.failed else 0


def print_table(result) -> None:
    print(f"{'part':20s} {'status':10s} {'film in tol':>11s} {'min/max µm':>13s} "
          f"{'cycle s':>8s} {'plan s':>7s}  warnings")  # fmt: skip
    for r in result.rows:
        status = "done" if r.reused else r.status
        if r.status != "planned":
            print(f"{r.part:20s} {status:10s} {r.reason}")
            continue
        print(
            f"{r.part:20s} {status:10s} {r.film_in_tolerance_pct:10.1f}% "
            f"{r.film_min_um:6.1f}/{r.film_max_um:<6.1f} {r.cycle_time_s:8.1f} "
            f"{r.plan_seconds or 0:7.1f}  {len(r.warnings) or ''}"
        )
    c = result.summary["counts"]
    print(
        f"{c['planned']} planned ({c['reused']} from an earlier run, {c['with_warnings']} with "
        f"warnings), {c['failed']} failed in {result.summary['wall_s']:.0f} s"
    )
    print(f"wrote         {result.out}/ (summary.csv, summary.json, index.html)", flush=True)
