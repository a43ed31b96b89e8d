"""`spraystack run` with the valve and cell I/O on the simulated PLC over Modbus/TCP: the
film laid from the PLC valve's real state matches the plan, run.json carries the Modbus
figures. The demo hood cell itself (sim_configs/hood_plc.yaml) is the slow test."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def run_cli(cfg: Path, out: Path):
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "run", str(cfg), "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )


def plate_on_plc(tmp_path: Path, **plc) -> Path:
    """The plate demo with the hood_plc.yaml hardware section (no Meshcat: faster)."""
    cell = yaml.safe_load((ROOT / "sim_configs" / "plate.yaml").read_text())
    hardware = yaml.safe_load((ROOT / "sim_configs" / "hood_plc.yaml").read_text())["hardware"]
    del cell["sim"]
    hardware["arm"]["meshcat"] = False
    hardware["valve"].update(plc)
    hardware["io"] = hardware["valve"]
    cell["hardware"] = hardware
    path = tmp_path / "plate_plc.yaml"
    path.write_text(yaml.safe_dump(cell, sort_keys=False))
    return path


def check_report(r: dict) -> None:
    assert r["completed"] and r["stop_reason"] is None, r["stop_reason"]
    assert r["thickness_um"]["vertex_difference_um"]["max_abs"] < 1.0  # µm, per vertex
    m = r["drivers"]["modbus-plc"]
    assert m["simulated_plc"] and m["link_lost"] is None and not m["plc_watchdog_trips_s"]
    for key in ("round_trip_ms_configure", "round_trip_ms_run", "valve_command_latency_ms"):
        assert {"p50", "p99", "max"} <= set(m[key]), key
    strokes = m["valve_per_stroke"]
    assert strokes and all(abs(s["plc_valve_minus_planned_ms"]) < 1e-6 for s in strokes)
    assert r["hardware"]["valve"]["driver"] == "modbus-plc"


def test_plate_run_with_the_valve_on_the_simulated_plc(tmp_path):
    res = run_cli(plate_on_plc(tmp_path), tmp_path / "run")
    assert res.returncode == 0, (res.stdout[-1500:], res.stderr[-1500:])
    check_report(json.loads(res.stdout))


def test_a_plc_killed_mid_run_from_the_config_is_a_safe_stop(tmp_path):
    res = run_cli(
        plate_on_plc(tmp_path, plc={"faults": [{"kind": "kill", "at_s": 3.0}]}), tmp_path / "run"
    )
    r = json.loads(res.stdout) if res.stdout.strip().startswith("{") else None
    assert r is not None, res.stderr[-2000:]
    assert not r["completed"] and "PLC" in r["stop_reason"]
    assert r["executor"]["final_arm_enabled"] is False
    events = (tmp_path / "run" / "events.jsonl").read_text()
    assert "watchdog closes the valve" in events
    assert r["drivers"]["modbus-plc"]["plc_watchdog_trips_s"]


@pytest.mark.slow
def test_hood_plc_demo_cell_completes(tmp_path):
    res = run_cli(ROOT / "sim_configs" / "hood_plc.yaml", tmp_path / "run")
    assert res.returncode == 0, (res.stdout[-1500:], res.stderr[-1500:])
    check_report(json.loads(res.stdout))
