"""`spraystack run` with the valve and cell I/O on the simulated PLC over Modbus/TCP: hosted
with the cell (the ``simulated:`` section, lock-step), and as a process of its own reached in
real time (as a real PLC would be). The film laid from the PLC valve's real state matches the
plan, run.json carries the Modbus figures and what was commanded, and the PLC shows no fault
after the run. The demo hood cell itself (sim_configs/hood_plc.yaml) is the slow test."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def run_cli(cfg: Path, out: Path, *extra: str):
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "run", str(cfg), "--out", str(out), "--json", *extra],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )


def plate_on_plc(tmp_path: Path, simulated: dict | None = None, **plc) -> Path:
    """The plate demo with the hood_plc.yaml hardware (no Meshcat: faster); its PLC hosted
    with the cell (``simulated``), or another process's (``plc`` sets host / port)."""
    cell = yaml.safe_load((ROOT / "sim_configs" / "plate.yaml").read_text())
    hood = yaml.safe_load((ROOT / "sim_configs" / "hood_plc.yaml").read_text())
    del cell["sim"]
    hardware = hood["hardware"]
    hardware["arm"]["meshcat"] = False
    hardware["valve"].update(plc)
    hardware["io"] = hardware["valve"]
    cell["hardware"] = hardware
    if simulated is not None:
        cell["simulated"] = {"valve": simulated}
    path = tmp_path / "plate_plc.yaml"
    path.write_text(yaml.safe_dump(cell, sort_keys=False))
    return path


def check_report(r: dict) -> None:
    assert r["completed"] and r["stop_reason"] is None, r["stop_reason"]
    m = r["drivers"]["modbus-plc"]
    assert m["link_lost"] is None
    for key in ("round_trip_ms_configure", "round_trip_ms_run", "valve_command_latency_ms"):
        assert {"p50", "p99", "max"} <= set(m[key]), key
    strokes = m["valve_per_stroke"]
    assert strokes and all("open_delay_ms" in s for s in strokes)
    (sp,) = m["commanded"]["setpoints"]  # paint6's gun: 300 of 600 ml/min, air 0.6 / 0.5
    assert (sp["flow_setpoint"], sp["atomising_air_setpoint"], sp["fan_air_setpoint"]) == (
        0.5,
        0.6,
        0.5,
    )
    assert r["hardware"]["valve"]["driver"] == "modbus-plc"


def test_plate_run_with_the_valve_on_the_simulated_plc(tmp_path):
    res = run_cli(plate_on_plc(tmp_path, simulated={}), tmp_path / "run")
    assert res.returncode == 0, (res.stdout[-1500:], res.stderr[-1500:])
    r = json.loads(res.stdout)
    check_report(r)
    assert r["thickness_um"]["vertex_difference_um"]["max_abs"] < 1.0  # µm, per vertex
    strokes = r["drivers"]["modbus-plc"]["valve_per_stroke"]
    assert all(abs(s["paint_start_late_ms"]) <= 4.0 + 1e-6 for s in strokes)  # 1 period


def test_a_plc_killed_mid_run_from_the_config_is_a_safe_stop(tmp_path):
    cfg = plate_on_plc(tmp_path, simulated={"faults": [{"kind": "plc_kill", "at_s": 3.0}]})
    res = run_cli(cfg, tmp_path / "run")
    r = json.loads(res.stdout) if res.stdout.strip().startswith("{") else None
    assert r is not None, res.stderr[-2000:]
    assert not r["completed"] and "PLC" in r["stop_reason"]
    assert r["executor"]["final_arm_enabled"] is False
    events = (tmp_path / "run" / "events.jsonl").read_text()
    assert "watchdog closes it within" in events and "valve confirmed closed" not in events


@pytest.mark.slow
def test_realtime_plate_against_a_plc_in_another_process(tmp_path):
    """The PLC as another machine would be: its own process, reached over TCP; the run in
    real time (wide margins: this shared VM). Afterwards the PLC shows no fault: the program
    ended before the heartbeat stopped."""
    received = tmp_path / "received.jsonl"
    cfg = plate_on_plc(tmp_path, port=1, watchdog_s=0.3, max_snapshot_age_s=0.3)
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drivers.sim_plc",
            "--map",
            str(cfg),
            "--port",
            "0",
            "--watchdog-s",
            "0.3",
            "--until-stdin-closes",
            "--received",
            str(received),
        ],  # fmt: skip
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        port = json.loads(server.stdout.readline())["port"]
        cell = yaml.safe_load(cfg.read_text())
        for role in ("valve", "io"):
            cell["hardware"][role]["port"] = port
        cfg.write_text(yaml.safe_dump(cell, sort_keys=False))
        res = run_cli(cfg, tmp_path / "run", "--realtime", "--no-replay")
    finally:
        out, _ = server.communicate(timeout=60)
    assert res.returncode == 0, (res.stdout[-1500:], res.stderr[-1500:])
    check_report(json.loads(res.stdout))
    plc = json.loads(out.splitlines()[-1])
    assert plc["fault_code"] == 0 and not plc["watchdog_trips_s"] and plc["program_ends_s"]
    writes = [json.loads(line) for line in received.read_text().splitlines()]
    names = [w["signal"] for w in writes if "signal" in w]
    assert names.index("flow_setpoint") < names.index("valve_open", names.index("program_active"))
    assert [w["value"] for w in writes if w.get("signal") == "program_active"] == [True, False]


@pytest.mark.slow
def test_hood_plc_demo_cell_completes(tmp_path):
    res = run_cli(ROOT / "sim_configs" / "hood_plc.yaml", tmp_path / "run")
    assert res.returncode == 0, (res.stdout[-1500:], res.stderr[-1500:])
    check_report(json.loads(res.stdout))
