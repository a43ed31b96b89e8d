"""`spraystack batch`: a catalogue planned on Dask — a 2-worker LocalCluster on 127.0.0.1 and
a separately started `dask scheduler` + `dask worker`; failed rows, resume, the summary
against the parts' own reports, the catalogue's one-line errors."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import psutil
import pytest
import yaml

from stack.errors import ConfigError
from stack.jobs.batch import BatchOptions, connect, run_batch
from stack.jobs.outdir import OUTPUTS, check_output_directory
from stack.scenario.catalogue import load_catalogue
from stack.surface.corpus import write_corpus

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"
DASK = Path(sys.executable).with_name("dask")


def write_catalogue(folder: Path, parts: list[dict], name: str = "catalogue.yaml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump({"template": str(PLATE_CELL), "parts": parts}))
    return path


@pytest.fixture(scope="module")
def part_files(tmp_path_factory) -> Path:
    """Two small corpus parts and a binary STL cut off mid-file."""
    folder = tmp_path_factory.mktemp("parts")
    files = {p.name: Path(p.path) for p in write_corpus(folder, ["bracket", "inch_block"])}
    (folder / "broken.stl").write_bytes(files["bracket"].read_bytes()[:300])
    return folder


THREE_PARTS = [
    {"name": "bracket", "mesh": "bracket_mm.stl", "units": "mm"},
    {"mesh": "machined_block.stl", "units": "in"},
    {"name": "broken", "mesh": "broken.stl", "units": "mm"},
]


def listening(pid: int) -> list[tuple[str, int, str]]:
    """(address, port, process) of every listening socket of ``pid`` and its children."""
    root = psutil.Process(pid)
    out = []
    for proc in [root, *root.children(recursive=True)]:
        try:
            conns = proc.net_connections(kind="inet")
        except psutil.NoSuchProcess:
            continue
        out += [(c.laddr.ip, c.laddr.port, proc.name()) for c in conns if c.status == "LISTEN"]
    return out


@pytest.fixture(scope="module")
def batch(part_files, tmp_path_factory):
    """The three parts on a 2-worker LocalCluster (kept open for the module's re-runs)."""
    catalogue = write_catalogue(part_files, THREE_PARTS)
    out = tmp_path_factory.mktemp("batch") / "out"
    with connect(None, workers=2) as cluster:
        sockets = listening(os.getpid())
        seen = []
        result = run_batch(load_catalogue(catalogue), out, cluster, progress=seen.append)
        yield SimpleNamespace(
            cluster=cluster, catalogue=catalogue, out=out, result=result, sockets=sockets
        )


def test_every_endpoint_on_loopback(batch):
    c = batch.cluster
    assert c.local and c.workers == 2
    assert c.scheduler.startswith("tcp://127.0.0.1:")
    assert c.dashboard.startswith("http://127.0.0.1:")
    info = c.client.scheduler_info()["workers"]
    assert len(info) == 2
    for address, w in info.items():
        assert address.startswith("tcp://127.0.0.1:")
        assert w["nanny"].startswith("tcp://127.0.0.1:")
        assert w["memory_limit"] > 0
    # scheduler, its dashboard, two nannies, two workers: all loopback
    assert len(batch.sockets) >= 6
    assert {ip for ip, _, _ in batch.sockets} == {"127.0.0.1"}, batch.sockets


def _worker_state() -> tuple:
    import dask

    return (
        os.getppid(),
        os.environ.get("OPENBLAS_NUM_THREADS"),
        dask.config.get("distributed.admin.tick.interval"),
        dask.config.get("distributed.worker.profile.enabled"),
    )


def test_workers_are_forked_from_the_planner_template(batch):
    """The local cluster's workers come from one forkserver that imported the planner: no
    part paid for Drake's import (a spawned worker's first part takes ~1 s for it), one BLAS
    thread each, Dask's book-keeping slowed and its profiler off."""
    state = batch.cluster.client.run(_worker_state)
    parents = {ppid for ppid, *_ in state.values()}
    assert len(parents) == 1 and os.getpid() not in parents, parents
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "1")
    assert all(tuple(rest) == (blas, "1s", False) for _, *rest in state.values()), state
    for report in batch.out.glob("*/report.json"):
        assert json.loads(report.read_text())["batch"]["import_seconds"] < 0.25, report


def test_the_batch_parser_imports_nothing_heavy():
    """The CLI starts the worker template before it reads the catalogue: building its
    parser must not import the planner, the scenario models or Dask."""
    code = (
        "import sys; from stack.cli import build_parser; build_parser(['batch', 'c.yaml']); "
        "print(sorted(m for m in ('stack.scenario', 'stack.jobs.plan', 'distributed', "
        "'pydrake', 'numba', 'scipy', 'trimesh') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]", res.stdout


def test_two_planned_one_failed(batch):
    rows = {r.part: r for r in batch.result.rows}
    assert list(rows) == ["bracket", "machined_block", "broken"]
    assert [r.status for r in rows.values()] == ["planned", "planned", "failed"]
    broken = rows["broken"]
    assert "broken.stl" in broken.reason and "not a readable mesh" in broken.reason
    assert "\n" not in broken.reason
    assert not (batch.out / "broken").exists()
    for name in ("bracket", "machined_block"):
        folder = batch.out / name
        check_output_directory(folder, "plan")  # a plan output, as `spraystack plan` writes
        names = {p.name for p in folder.iterdir()}
        assert {"trajectory.npz", "trajectory.csv", "report.json", "thickness_map.png"} <= names
        assert names <= OUTPUTS["plan"][1]
        assert (batch.out / "thumbnails" / f"{name}.png").is_file()
    check_output_directory(batch.out, "batch")


def test_summary_files_agree_with_the_parts_reports(batch):
    doc = json.loads((batch.out / "summary.json").read_text())
    assert doc["finished"] and not doc["interrupted"]
    assert doc["counts"]["planned"] == 2 and doc["counts"]["failed"] == 1
    with open(batch.out / "summary.csv", newline="") as f:
        table = {r["part"]: r for r in csv.DictReader(f)}
    html = (batch.out / "index.html").read_text()
    catalogue = load_catalogue(batch.catalogue)
    for row in doc["parts"]:
        line = table[row["part"]]
        assert line["status"] == row["status"]
        if row["status"] != "planned":
            assert line["reason"] == row["reason"] and row["folder"] is None
            continue
        report = json.loads((batch.out / row["part"] / "report.json").read_text())
        t = report["thickness_um"]
        assert row["film_in_tolerance_pct"] == pytest.approx(100 * t["within_tolerance_fraction"])
        assert (row["film_min_um"], row["film_max_um"]) == (t["min"], t["max"])
        assert row["cycle_time_s"] == report["cycle_time_s"]
        te = 100 * report["coating"]["transfer_efficiency"]
        assert row["transfer_efficiency_pct"] == pytest.approx(te)
        assert row["warnings"] == report["warnings"]
        assert row["input_sha256"] == report["batch"]["input_sha256"]
        part = catalogue.part(row["part"])
        assert row["input_sha256"] == part.input_sha256(BatchOptions().hashed())
        assert float(line["film_min_um"]) == pytest.approx(t["min"], rel=1e-3)
        assert float(line["cycle_time_s"]) == pytest.approx(report["cycle_time_s"], rel=1e-3)
        assert f'href="{row["part"]}/"' in html
        assert f'src="thumbnails/{row["part"]}.png"' in html
    assert "not a readable mesh" in html


def test_a_part_is_planned_as_spraystack_plan_plans_it(batch, tmp_path, cli):
    """The batch's bracket and `spraystack plan` of the same cell: the same trajectory and
    the same report, apart from the seconds and the batch's own record."""
    part = load_catalogue(batch.catalogue).part("bracket")
    cell = tmp_path / "cell.yaml"
    cell.write_text(yaml.safe_dump(part.cell))
    res = cli("plan", str(cell), "--out", str(tmp_path / "plan"))
    assert res.returncode == 0, res.stderr
    mine, theirs = batch.out / "bracket", tmp_path / "plan"
    assert {p.name for p in mine.iterdir()} == {p.name for p in theirs.iterdir()}
    with np.load(mine / "trajectory.npz") as a, np.load(theirs / "trajectory.npz") as b:
        assert np.array_equal(a["q"], b["q"]) and np.array_equal(a["time_s"], b["time_s"])
    a, b = (json.loads((d / "report.json").read_text()) for d in (mine, theirs))
    assert a.pop("batch")["part"] == "bracket"
    assert _diff(a, b) == []


def _diff(a, b, at="") -> list[str]:
    """Where two reports differ, but for the time things took (keys named "...seconds...")."""
    if "seconds" in at.rsplit(".", 1)[-1]:
        return []
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        return [d for k in keys for d in _diff(a.get(k), b.get(k), f"{at}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [
            d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _diff(x, y, f"{at}.{i}")
        ]
    return [] if a == b else [f"{at}: {a!r} != {b!r}"]


def test_rerun_plans_only_what_changed(batch, part_files):
    before = {n: (batch.out / n / "report.json").stat().st_mtime_ns for n in ("bracket",)}
    again = run_batch(load_catalogue(batch.catalogue), batch.out, batch.cluster)
    rows = {r.part: r for r in again.rows}
    assert rows["bracket"].reused and rows["machined_block"].reused
    assert rows["broken"].status == "failed" and not rows["broken"].reused  # tried again
    assert (batch.out / "bracket" / "report.json").stat().st_mtime_ns == before["bracket"]
    # a per-part override changes that part's input hash only
    changed = [dict(THREE_PARTS[0], raster={"standoff_mm": 110}), *THREE_PARTS[1:]]
    catalogue = write_catalogue(part_files, changed, "changed.yaml")
    third = run_batch(load_catalogue(catalogue), batch.out, batch.cluster)
    rows = {r.part: r for r in third.rows}
    assert rows["bracket"].status == "planned" and not rows["bracket"].reused
    assert rows["machined_block"].reused
    report = json.loads((batch.out / "bracket" / "report.json").read_text())
    assert report["batch"]["input_sha256"] == rows["bracket"].input_sha256


def test_cli_resumes_on_a_local_cluster(batch, part_files, cli):
    """The same command on the planned parts: nothing to plan, exit 0, each row from the
    earlier run; the dashboard's address printed."""
    catalogue = write_catalogue(part_files, THREE_PARTS[:2], "done.yaml")
    # another test may have re-planned a part with other settings into the same folder
    run_batch(load_catalogue(catalogue), batch.out, batch.cluster)
    res = cli("batch", str(catalogue), "--out", str(batch.out), "--workers", "1")
    assert res.returncode == 0, res.stderr
    assert "machined_block       done" in res.stdout
    assert "2 planned (2 from an earlier run" in res.stdout
    assert "dashboard http://127.0.0.1:" in res.stderr


def test_a_separate_scheduler_and_worker(part_files, tmp_path, cli):
    """`dask scheduler` + `dask worker` started on 127.0.0.1 by hand, the same command with
    --scheduler: a planned part, a refused plan and a broken mesh as rows."""
    parts = [
        {"mesh": "machined_block.stl", "units": "in"},
        {"name": "out-of-reach", "mesh": "machined_block.stl", "units": "in",
         "pose": {"xyz": [6.0, 0.0, 0.0]}},
        {"name": "broken", "mesh": "broken.stl", "units": "mm"},
    ]  # fmt: skip
    catalogue = write_catalogue(part_files, parts, "remote.yaml")
    scheduler_file = tmp_path / "scheduler.json"
    procs = [
        subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(scheduler_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [str(DASK), "worker", "--scheduler-file", str(scheduler_file),
                 "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1",
                 "--dashboard-address", "127.0.0.1:0"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
        )  # fmt: skip
        out = tmp_path / "out"
        res = cli("batch", str(catalogue), "--out", str(out), "--scheduler", address, "--json")
        sockets = [s for p in procs for s in listening(p.pid)]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    assert res.returncode == 1, res.stderr
    doc = json.loads(res.stdout)
    assert doc["cluster"]["scheduler"] == address and not doc["cluster"]["local"]
    rows = {r["part"]: r for r in doc["parts"]}
    assert rows["machined_block"]["status"] == "planned"
    assert rows["out-of-reach"]["status"] == "failed"
    assert "reach" in rows["out-of-reach"]["reason"]
    assert "not a readable mesh" in rows["broken"]["reason"]
    assert (out / "machined_block" / "trajectory.npz").is_file()
    assert sockets and {ip for ip, _, _ in sockets} == {"127.0.0.1"}, sockets


def test_a_worker_plans_from_the_carried_file(part_files, tmp_path):
    """A worker that cannot see the catalogue's file plans from the bytes the task
    carries (a cluster without a shared path)."""
    from dataclasses import replace

    from stack.jobs.batch.run import part_task
    from stack.jobs.batch.task import CarriedFile, plan_part

    catalogue = load_catalogue(write_catalogue(part_files, THREE_PARTS[1:2], "one.yaml"))
    part = catalogue.parts[0]
    task, payloads = part_task(part, "x" * 64, BatchOptions())
    gone = str(tmp_path / "elsewhere" / "machined_block.stl")  # not on this "worker"
    cell = {**task.cell, "workpiece": {**task.cell["workpiece"], "mesh": gone}}
    moved = replace(task, cell=cell, files=(CarriedFile(gone, task.files[0].sha256),))
    outcome = plan_part(moved, {gone: payloads[part.files[0]]})
    assert outcome.status == "planned", outcome.reason
    assert outcome.report["batch"]["carried_files"] is True
    assert "report.json" in outcome.files and "trajectory.npz" in outcome.files


# ------------------------------------------------------------------ the catalogue at load
def bad(tmp_path: Path, doc) -> str:
    path = tmp_path / "cat.yaml"
    path.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    with pytest.raises(ConfigError) as err:
        load_catalogue(path)
    text = str(err.value)
    assert "\n" not in text
    return text


def test_catalogue_errors_name_the_entry(tmp_path, part_files):
    mesh = str(part_files / "bracket_mm.stl")
    t = str(PLATE_CELL)
    assert "parts: " in bad(tmp_path, {"template": t, "parts": []})
    assert "did you mean 'parts'" in bad(tmp_path, {"template": t, "prts": [{"mesh": mesh}]})
    text = bad(tmp_path, {"template": t, "parts": [{"mesh": mesh, "rastr": {}}]})
    assert "parts.0" in text and "did you mean 'raster'" in text
    text = bad(tmp_path, {"template": t, "parts": [{"name": "b", "mesh": mesh, "units": "ft"}]})
    assert text.startswith(f"{tmp_path / 'cat.yaml'}: parts.0 (b): units: ")  # not workpiece.
    text = bad(
        tmp_path,
        {"template": t, "parts": [{"mesh": mesh}, {"mesh": mesh, "raster": {"standoff_mm": -5}}]},
    )
    assert "parts.1: name: 'bracket_mm' is also parts.0's" in text  # both default to it
    text = bad(
        tmp_path,
        {"template": t, "parts": [{"name": "a", "mesh": mesh, "raster": {"standoff_mm": -5}}]},
    )
    assert "parts.0 (a): raster.standoff_mm: " in text
    text = bad(tmp_path, {"template": t, "parts": [{"mesh": "nowhere.stl"}]})
    assert "parts.0 (nowhere): mesh: " in text and "no such file" in text
    for name in ("../x", "thumbnails", ".hidden"):
        assert "cannot name" in bad(
            tmp_path, {"template": t, "parts": [{"name": name, "mesh": mesh}]}
        )
    text = bad(tmp_path, {"template": "nope.yaml", "parts": [{"mesh": mesh}]})
    assert "no such cell file" in text
    text = bad(tmp_path, {"template": {"raster": {"standof_mm": 1}}, "parts": [{"mesh": mesh}]})
    assert "template" in text and "did you mean 'standoff_mm'" in text
    text = bad(tmp_path, {"parts": [{"mesh": mesh, "workpiece": {"mesh": mesh}}]})
    assert "given twice" in text


def test_paths_are_relative_to_the_file_that_names_them(tmp_path, part_files):
    """A template's mesh is relative to the template, a part's to the catalogue."""
    cells = tmp_path / "cells"
    cells.mkdir()
    (cells / "block.stl").write_bytes((part_files / "machined_block.stl").read_bytes())
    (cells / "cell.yaml").write_text(
        PLATE_CELL.read_text().replace("mesh: demo:plate", "mesh: block.stl\n  units: in")
    )
    (tmp_path / "own.stl").write_bytes((part_files / "bracket_mm.stl").read_bytes())
    path = tmp_path / "cat.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "template": "cells/cell.yaml",
                "parts": [{"name": "variant", "paint": {"target_um": 40}}, {"mesh": "own.stl"}],
            }
        )
    )
    cat = load_catalogue(path)
    assert cat.parts[0].scenario.workpiece.mesh == str((cells / "block.stl").resolve())
    assert cat.parts[0].scenario.paint.target_um == 40
    assert cat.parts[1].scenario.workpiece.mesh == str((tmp_path / "own.stl").resolve())
    assert cat.parts[1].name == "own"
    assert cat.parts[0].input_sha256() != cat.parts[1].input_sha256()
    # the cell that travels needs neither folder: every path in it is absolute
    assert cat.parts[0].cell["workpiece"]["mesh"] == str((cells / "block.stl").resolve())


def test_shipped_catalogue_loads():
    cat = load_catalogue(ROOT / "sim_configs" / "catalogue.yaml")
    names = [p.name for p in cat.parts]
    assert {"plate", "hood", "compound", "bracket", "bracket-truncated"} <= set(names)
    assert all(os.path.isfile(f) for p in cat.parts for f in p.files)


# ------------------------------------------------------------------ slow: faults
@pytest.mark.slow
def test_a_dead_worker_is_retried_once_then_reported(part_files, tmp_path):
    """SIGKILL the worker planning a part: the part runs again on another and is planned;
    kill that one too and the part is a failed row. The batch goes on."""
    import threading

    parts = [{"name": "once", "mesh": "machined_block.stl", "units": "in"},
             {"name": "twice", "mesh": "bracket_mm.stl", "units": "mm"}]  # fmt: skip
    catalogue = load_catalogue(write_catalogue(part_files, parts, "kill.yaml"))
    kills = {"once": 1, "twice": 2}
    killed: dict[str, list[str]] = {"once": [], "twice": []}
    with connect(None, workers=2) as cluster:
        client = cluster.client
        stop = threading.Event()

        def killer():
            while not stop.is_set():
                pids = client.run(os.getpid)
                for worker, keys in client.processing().items():
                    for key in keys:
                        name = str(key).split("-")[1]
                        if len(killed[name]) < kills[name] and worker not in killed[name]:
                            time.sleep(1.0)  # let it start planning
                            os.kill(pids[worker], signal.SIGKILL)
                            killed[name].append(worker)
                            print("KILL", name, worker, client.processing(), flush=True)
                time.sleep(0.2)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        try:
            result = run_batch(catalogue, tmp_path / "out", cluster)
        finally:
            stop.set()
            thread.join(10)
    rows = {r.part: r for r in result.rows}
    assert len(killed["once"]) == 1 and len(killed["twice"]) == 2
    assert rows["once"].status == "planned"
    assert rows["twice"].status == "failed"
    assert "died on each of 2 tries" in rows["twice"].reason


@pytest.mark.slow
def test_ctrl_c_cancels_and_the_rerun_plans_the_rest(part_files, tmp_path):
    parts = [{"name": f"block-{k}", "mesh": "machined_block.stl", "units": "in",
              "paint": {"target_um": 40 + k}} for k in range(5)]  # fmt: skip
    catalogue = write_catalogue(part_files, parts, "stop.yaml")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "stack.cli", "batch", str(catalogue), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline:
        summary = out / "summary.json"
        if summary.is_file():
            doc = json.loads(summary.read_text())
            if any(r["status"] == "planned" for r in doc["parts"]):
                break
        time.sleep(0.5)
    children = psutil.Process(proc.pid).children(recursive=True)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "the same command plans the rest" in err
    doc = json.loads((out / "summary.json").read_text())
    assert doc["interrupted"]
    done = [r["part"] for r in doc["parts"] if r["status"] == "planned"]
    assert done and all(r["status"] in ("planned", "cancelled") for r in doc["parts"])
    psutil.wait_procs(children, timeout=30)
    assert not [c for c in children if c.is_running()], "workers left behind"
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    again = json.loads((out / "summary.json").read_text())
    reused = [r["part"] for r in again["parts"] if r["reused"]]
    assert set(reused) == set(done)
    assert all(r["status"] == "planned" for r in again["parts"])
