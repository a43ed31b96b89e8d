"""`spraystack deploy` against `spraystack virtual-cell` in another process: CAN frames over
the virtual cell's loopback bus (python-can-remote served on 127.0.0.1), the PLC over Modbus
TCP on 127.0.0.1, faults injected through the virtual cell's control port mid-stroke. Every
process started here is killed in a fixture's teardown."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import can
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "sim_configs" / "virtual_panel.yaml"


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(tmp: Path, name: str = "cell.yaml", **deploy) -> Path:
    """The demo virtual cell with ports of its own (tests may run beside other cells; the
    CAN bus on an ephemeral port, as in the demo)."""
    data = yaml.safe_load(CONFIG.read_text(encoding="utf-8"))
    data["workpiece"]["mesh"] = str(ROOT / "sim_configs" / "virtual_panel.obj")
    vc = data["virtual_cell"]
    assert vc["replaces"]["arm"]["bus"]["channel"] == "ws://127.0.0.1:0/"
    vc["replaces"]["valve"]["port"] = _free_tcp_port()
    vc["control_port"] = _free_tcp_port()
    data["deploy"].update({"directory": str(tmp / Path(name).stem / "deploy"), **deploy})
    path = tmp / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


class VirtualCell:
    """`spraystack virtual-cell` as a subprocess."""

    def __init__(self, config: Path, out: Path):
        self.config, self.out = config, out
        data = yaml.safe_load(config.read_text())
        self.port = data["virtual_cell"]["control_port"]
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 120.0) -> VirtualCell:
        self.out.mkdir(parents=True, exist_ok=True)
        self.stdout = open(self.out / "virtual_cell.stdout", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "stack.cli", "virtual-cell", str(self.config),
             "--out", str(self.out)],
            stdout=self.stdout, stderr=subprocess.STDOUT, env={**os.environ},
        )  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, (self.out / "virtual_cell.stdout").read_text()
            try:
                self.request("status")
                return self
            except OSError:
                time.sleep(0.2)
        raise AssertionError("virtual cell did not answer on its control port")

    def request(self, cmd: str, **params) -> dict:
        from stack.jobs.virtual_cell.control import request

        return request(self.port, cmd, **params)

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.stdout.close()


def deploy(
    config: Path, stage: str, *args: str, timeout: float = 300, virtual: bool = True
) -> subprocess.CompletedProcess:
    where = ["--virtual"] if virtual else []
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "deploy", str(config), stage, *where, *args],
        capture_output=True, text=True, timeout=timeout, env={**os.environ},
    )  # fmt: skip


def deploy_background(config: Path, stage: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "stack.cli", "deploy", str(config), stage, "--virtual", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ},
    )  # fmt: skip


def manifest(config: Path) -> dict:
    data = yaml.safe_load(config.read_text())
    return json.loads((Path(data["deploy"]["directory"]) / "manifest.json").read_text())


def wait_for_paint(
    cell: VirtualCell, proc: subprocess.Popen, timeout_s: float = 60.0, extra_s: float = 0.3
) -> None:
    """Until paint flows at the virtual PLC's gun (mid-stroke), then ``extra_s`` more."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        if cell.request("status")["plc"]["valve_flowing"]:
            time.sleep(extra_s)
            return
        time.sleep(0.02)
    raise AssertionError("the valve never opened")


def assert_logs_complete(run_dir: Path) -> None:
    """execution_log.csv: every line whole, the stop rows there; events.jsonl ends with the
    summary."""
    text = (run_dir / "execution_log.csv").read_text()
    assert text.endswith("\n")
    lines = text.splitlines()
    width = len(lines[0].split(","))
    assert all(len(line.split(",")) == width for line in lines)
    assert any(",stop," in line for line in lines), "no safe-stop cycles in the log"
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert "fault" in kinds and kinds[-1] == "summary"


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """A virtual cell for the module (check has planned the program once)."""
    tmp = tmp_path_factory.mktemp("deploy")
    config = write_config(tmp, speed_overrides_pct=[50, 100])
    vc = VirtualCell(config, tmp / "virtual_cell")
    try:
        vc.start()
        r = deploy(config, "check")  # plans the program into the deployment directory
        assert r.returncode == 0, r.stdout + r.stderr
        yield vc
    finally:
        vc.stop()


def _stage(config: Path, stage: str) -> dict:
    return manifest(config)["stages"][stage]


def test_check_then_run_then_estop_mid_stroke(cell):
    """The default-run end-to-end test: check passes (drives' identities and firmware, the
    PLC's answers in the manifest), a production run completes and lays film, and an E-stop
    mid-stroke ends in a safe stop with the valve shut."""
    r = deploy(cell.config, "check")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "✗" not in r.stdout and "checks passed" in r.stdout
    m = manifest(cell.config)
    assert m["target"] == "virtual cell"
    assert [d["firmware"] for d in m["devices"]["drives"]] == ["1.0.0"] * 6
    assert m["devices"]["drives"][0]["vendor_id"] == 0x00535053
    assert m["devices"]["plc"]["answers"]["plc_ready"] is True
    assert len(m["config"]["sha256"]) == 64 and len(m["urdf"]["sha256"]) == 64
    assert m["trajectory"]["sha256"] and m["versions"]["python-can"]

    cell.request("film_reset")
    r = deploy(cell.config, "run")
    assert r.returncode == 0, r.stdout + r.stderr
    run = _stage(cell.config, "run")
    assert run["result"] == "OK" and run["steps"][-1]["completed"]
    assert run["steps"][-1]["valve_reported_open_s"] > 3.0
    assert (Path(run["dir"]) / "bus_trace.log").stat().st_size > 0
    film = cell.request("film")
    assert 40 < film["samples"]["mean"] < 60  # laid from the PLC valve's real state

    proc = deploy_background(cell.config, "run")
    try:
        wait_for_paint(cell, proc)
        cell.request("fault", kind="estop")
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        cell.request("clear", kind="estop")
    assert proc.returncode == 1, out
    run = _stage(cell.config, "run")
    assert run["result"] == "SAFE_STOP"
    assert "E-stop" in run["steps"][-1]["stop_reason"]
    assert run["steps"][-1]["final_valve_open"] is False
    assert not cell.request("status")["plc"]["valve_flowing"]
    assert_logs_complete(Path(run["dir"]))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "expect"),
    [
        ({"kind": "drive_fault", "joint": "joint_3", "emcy_code": 0x2310}, "2310"),
        ({"kind": "heartbeat_loss", "joint": "joint_2"}, "heartbeat"),
        ({"kind": "plc_link_drop"}, "PLC"),
    ],
    ids=["drive-emcy", "heartbeat-loss", "plc-link-drop"],
)
def test_fault_mid_stroke_ends_in_a_safe_stop(cell, fault, expect):
    proc = deploy_background(cell.config, "run")
    try:
        wait_for_paint(cell, proc)
        cell.request("fault", **fault)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        if fault["kind"] == "heartbeat_loss":
            cell.request("clear", kind="heartbeat_loss", joint=fault["joint"])
    assert proc.returncode in (1, 5), out
    run = _stage(cell.config, "run")
    step = run["steps"][-1]
    assert expect in step["stop_reason"] or any(expect in f for f in step["faults"]), step
    time.sleep(0.8)  # the PLC watchdog: 500 ms without heartbeat
    status = cell.request("status")
    assert not status["plc"]["valve_flowing"]  # shut by command or by the PLC watchdog
    if fault["kind"] == "plc_link_drop":
        assert status["plc"]["watchdog_trips_s"], "the PLC watchdog should have closed it"
    assert_logs_complete(Path(run["dir"]))


@pytest.mark.slow
def test_dry_run_commission_and_serve(cell):
    r = deploy(cell.config, "check")
    assert r.returncode == 0, r.stdout + r.stderr
    r = deploy(cell.config, "dry-run")
    assert r.returncode == 0, r.stdout + r.stderr
    cmp = _stage(cell.config, "dry-run")["comparison"]
    assert cmp["film_um"]["max_abs_difference"] <= cmp["film_um"]["limit"]

    cell.request("film_reset")
    r = deploy(cell.config, "commission", "--yes")
    assert r.returncode == 0, r.stdout + r.stderr
    com = _stage(cell.config, "commission")
    names = [s["step"] for s in com["steps"]]
    assert "program 50 % valve locked" in names and "program 100 % valve locked" in names
    assert names[-1] == "valve test"
    for s in com["steps"]:
        if "max_tcp_speed_mm_s" in s:
            assert s["max_tcp_speed_mm_s"] <= 250
        if "valve locked" in s["step"]:
            assert s["valve_commanded_open_s"] == 0 and s["completed"]
    slow = next(s for s in com["steps"] if s["step"] == "program 50 % valve locked")
    assert slow["duration_s"] == pytest.approx(2 * com["steps"][-3]["duration_s"], rel=0.01)
    assert com["steps"][-1]["valve_reported_open_s"] > 0.3  # the valve test sprayed
    assert cell.request("film")["samples"]["max"] < 1.0  # ... at the safe pose, not the part

    # the line: a part in the booth, cycle start pulsed every second (serve starts a cycle on
    # a rising edge only, so a start left high from before is never taken for a new one)
    cell.request("line", part_present=True, cycle_start=False)
    before = cell.request("status")["line"]["cycles_done"]
    proc = deploy_background(cell.config, "serve", "--cycles", "2", "--idle-timeout", "90")
    try:
        deadline = time.monotonic() + 180
        high = False
        while proc.poll() is None and time.monotonic() < deadline:
            high = not high
            cell.request("line", cycle_start=high)
            time.sleep(0.5)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        cell.request("line", part_present=False, cycle_start=False)
    assert proc.returncode == 0, out
    line = cell.request("status")["line"]
    assert line["cycles_done"] - before == 2 and line["results"][-2:] == [0, 0]
    serve = _stage(cell.config, "serve")
    assert [c["result_code"] for c in serve["cycles"]] == [0, 0]


def crosses(stdout: str) -> dict[str, str]:
    """Each ✗ line of a checklist and the fix printed under it."""
    lines = stdout.splitlines()
    out = {}
    for i, line in enumerate(lines):
        if line.startswith("✗"):
            fix = lines[i + 1].strip() if i + 1 < len(lines) else ""
            assert fix.startswith("fix: "), (line, fix)
            out[line] = fix[5:]
    return out


def test_missing_devices_are_refused_at_check_one_line_each(tmp_path):
    """No virtual cell running: each ✗ names the device, with its fix; exit 6. The fix is the
    virtual cell's (start it), never a real cell's wiring."""
    config = write_config(tmp_path)
    r = deploy(config, "check", timeout=120)
    assert r.returncode == 6, r.stdout + r.stderr
    bad = crosses(r.stdout)
    assert any("PLC" in line and "reachable" in line for line in bad), r.stdout
    assert any("CAN remote" in line and "no virtual cell answered" in line for line in bad)
    assert any("drives answer" in line and "cannot open CAN bus" in line for line in bad)
    for line, fix in bad.items():
        assert f"start `spraystack virtual-cell {config}`" in fix, (line, fix)
        assert "termination" not in fix and "cable" not in fix, (line, fix)
    assert manifest(config)["stages"]["check"]["ok"] is False


def test_the_real_cell_absent_is_refused_at_check_with_the_fixes(tmp_path):
    """Without --virtual: no can0 here, nothing listening at the PLC's address."""
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    data["hardware"]["valve"].update(host="127.0.0.1", port=_free_tcp_port(), reconnect_tries=1)
    data["hardware"]["io"] = data["hardware"]["valve"]
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    r = deploy(config, "check", timeout=120, virtual=False)
    assert r.returncode == 6, r.stdout + r.stderr
    bad = crosses(r.stdout)
    fix = {next(k for k in bad if key in k): key for key in ("can0", "reachable", "drives")}
    fix = {key: bad[line] for line, key in fix.items()}
    assert any("CAN socketcan:can0" in line and "/sys/class/net" in line for line in bad)
    assert any("PLC 127.0.0.1" in line and "reachable" in line for line in bad)
    assert any("drives answer" in line and "cannot open CAN bus" in line for line in bad)
    assert "modprobe" in fix["can0"] and "cable" in fix["reachable"]
    assert "120 Ω termination" in fix["drives"] and "node ids" in fix["drives"]
    assert not any("virtual-cell" in f for f in bad.values()), bad
    assert manifest(config)["target"] == "real cell"


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        (
            lambda d: d["deploy"].update(speed_overrides_pct=[0, 100]),
            "deploy.speed_overrides_pct.0",
        ),
        (lambda d: d["deploy"].update(reduced_speed_mm_s=400), "deploy.reduced_speed_mm_s"),
        (lambda d: d["virtual_cell"]["replaces"]["arm"].update(driver="fake"), "driver stays"),
        (
            lambda d: d["virtual_cell"]["replaces"]["arm"]["bus"].update(bitrate=5_000_000),
            "virtual_cell.replaces",
        ),
        (
            lambda d: d["virtual_cell"].update(
                faults=[{"kind": "drive_fault", "joint": "joint_9"}]
            ),
            "joint_9",
        ),
        (
            lambda d: d["virtual_cell"]["replaces"]["arm"]["bus"].update(
                channel="ws://192.168.10.5:15022/"
            ),
            "IPv4 loopback address only",
        ),
        (
            lambda d: d["virtual_cell"]["replaces"]["arm"].update(
                bus={"interface": "virtual", "channel": "x"}
            ),
            "not a bus the virtual cell serves",
        ),
    ],  # fmt: skip
    ids=[
        "override-0",
        "fast-reduced-speed",
        "virtual-driver",
        "bitrate",
        "fault-joint",
        "can-off-loopback",
        "can-in-process",
    ],  # fmt: skip
)
def test_bad_configs_are_refused_with_one_line(tmp_path, cli, edit, expect):
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    edit(data)
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    r = cli("deploy", str(config), "check", "--virtual")
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], r.stderr


def _sockets_of(pid: int) -> list[tuple[str, str]]:
    """(protocol, local address) of every TCP / UDP socket process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            link = os.readlink(fd)
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for row in Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]:
            cols = row.split()
            if cols[9] in inodes:
                found.append((proto, cols[1]))
    return found


def _loopback(hex_address: str) -> bool:
    host = hex_address.split(":")[0]
    if len(host) == 8:  # IPv4, little-endian: 127.x.y.z
        return host.endswith("7F")
    return host in ("00000000000000000000000001000000", "0000000000000000FFFF00000100007F")


def test_every_endpoint_of_the_virtual_cell_is_on_loopback(cell):
    """virtual_cell.json names the CAN bus it serves (its ephemeral port), the PLC and the
    control port, all on 127.0.0.1; every socket the process holds is bound there."""
    ep = json.loads((cell.out / "virtual_cell.json").read_text())
    assert ep["can"]["interface"] == "remote"
    can_port = urlsplit(ep["can"]["channel"]).port
    assert ep["can"]["channel"] == f"ws://127.0.0.1:{can_port}/" and can_port > 0
    assert ep["modbus"]["host"] == ep["control"]["host"] == "127.0.0.1"
    assert cell.request("endpoints")["can"]["channel"] == ep["can"]["channel"]
    printed = (cell.out / "virtual_cell.stdout").read_text()
    assert f"CAN remote:ws://127.0.0.1:{can_port}/" in printed
    sockets = _sockets_of(cell.proc.pid)
    assert len(sockets) >= 3, sockets  # CAN, PLC and control listeners at least
    assert all(_loopback(addr) for _, addr in sockets), sockets


@pytest.mark.parametrize("where", ["hardware", "virtual_cell"])
def test_udp_multicast_is_refused_in_one_line(tmp_path, cli, where):
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    bus = {"interface": "udp_multicast", "channel": "239.74.163.20", "port": 43120}
    if where == "hardware":
        data["hardware"]["arm"]["bus"] = bus
    else:
        data["virtual_cell"]["replaces"]["arm"]["bus"] = bus
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    for stage in (["check", "--virtual"], ["check"], ["run", "--virtual"]):
        r = cli("deploy", str(config), *stage)
        assert r.returncode == 2, r.stdout + r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert "arm.bus" in line and "udp_multicast" in line and "out of this machine" in line
        assert "interface: remote, channel: 'ws://127.0.0.1:PORT/'" in line
        assert "allow_off_host: true" in line
    r = cli("virtual-cell", str(config), "--out", str(tmp_path / "vc"))
    assert r.returncode == 2 and "out of this machine" in r.stderr
    assert not (tmp_path / "vc").exists()


def test_udp_multicast_with_allow_off_host_is_a_cross_for_a_real_cell(tmp_path, cli):
    """Allowed for a simulation spread over machines of a test network, never a real cell's
    bus: ✗ at check, and the drives are not asked over it (nothing sent)."""
    from stack.cli.plan import load_cell

    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    bus = {"interface": "udp_multicast", "channel": "239.74.163.20", "port": 43120,
           "allow_off_host": True}  # fmt: skip
    data["virtual_cell"]["replaces"]["arm"]["bus"] = bus
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    arm = load_cell(config).virtual_hardware().arm
    assert arm.bus.allow_off_host and "allow_off_host" not in arm.bus.can_kwargs()

    data["hardware"]["arm"]["bus"] = bus
    data["hardware"]["valve"].update(host="127.0.0.1", port=_free_tcp_port(), reconnect_tries=1)
    data["hardware"]["io"] = data["hardware"]["valve"]
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    r = cli("deploy", str(config), "check", "--trajectory", str(tmp_path / "none"))  # no plan
    assert r.returncode == 6, r.stdout + r.stderr
    bad = [line for line in r.stdout.splitlines() if line.startswith("✗")]
    assert any("CAN udp_multicast" in b and "leaves this machine" in b for b in bad), r.stdout
    assert any("drives answer" in b and "not asked" in b for b in bad), r.stdout


@pytest.mark.slow  # ~100 s on a loaded 2-core host; the buses' isolation itself: test_loopback_bus
def test_two_virtual_cells_at_once_keep_to_their_own_bus(tmp_path):
    """Two configs, two virtual cells on one machine (A on an ephemeral CAN port, B on a
    named one, B's drives on node ids 11-16), a program run on each at the same time: each
    completes, and each bus trace holds only its own drives' frames."""
    a = write_config(tmp_path, "a.yaml")
    b = write_config(tmp_path, "b.yaml")
    for config in (a, b):
        data = yaml.safe_load(config.read_text())
        # four real-time processes on a shared 2-core host, starving the PLCs' threads now
        # and then: this test is about the buses, so the margins for tracking and the PLC's
        # answers are wider than the demo's (a stall is not a cross-talk)
        data["executor"].update(
            watchdog_periods=40, following_error_deg=20, valve_confirm_margin_s=1.0
        )
        data["hardware"]["valve"]["max_snapshot_age_s"] = 1.0
        data["hardware"]["io"] = data["hardware"]["valve"]
        if config is b:
            data["virtual_cell"]["replaces"]["arm"]["bus"]["channel"] = (
                f"ws://127.0.0.1:{_free_tcp_port()}/"
            )
            for joint in data["hardware"]["arm"]["joints"].values():
                joint["node_id"] += 10
        config.write_text(yaml.safe_dump(data, sort_keys=False))
    cells = [VirtualCell(a, tmp_path / "vc_a"), VirtualCell(b, tmp_path / "vc_b")]
    runs = []
    try:
        for vc in cells:
            vc.start()
        channels = {vc.request("endpoints")["can"]["channel"] for vc in cells}
        assert len(channels) == 2, channels
        for config in (a, b):
            r = deploy(config, "check")
            assert r.returncode == 0, r.stdout + r.stderr
        runs = [deploy_background(config, "run") for config in (a, b)]
        outs = [p.communicate(timeout=240)[0] for p in runs]
        films = [vc.request("film")["samples"]["mean"] for vc in cells]
    finally:
        for p in runs:
            if p.poll() is None:
                p.kill()
        for vc in cells:
            vc.stop()
    for p, out in zip(runs, outs, strict=True):
        assert p.returncode == 0, out
    assert all(40 < f < 60 for f in films), films
    for config, own in ((a, range(1, 7)), (b, range(11, 17))):
        run = _stage(config, "run")
        frames = list(can.LogReader(str(Path(run["dir"]) / "bus_trace.log")))
        from_drives = {m.arbitration_id & 0x7F for m in frames if m.is_rx}
        addressed = {m.arbitration_id & 0x7F for m in frames if not m.is_rx} - {0}
        assert from_drives == set(own), (config.name, sorted(from_drives))
        assert addressed <= set(own), (config.name, sorted(addressed))


def test_virtual_without_a_virtual_cell_section_is_refused(tmp_path, cli):
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    del data["virtual_cell"]
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    r = cli("deploy", str(config), "check", "--virtual")
    assert r.returncode == 2 and "no virtual_cell: section" in r.stderr


@pytest.mark.parametrize("where", [[], ["--virtual"]], ids=["real", "virtual"])
def test_a_joint_without_a_drive_is_a_config_error_naming_what_to_add(tmp_path, cli, where):
    """Exit 2 and one line before anything is connected, as in every other command."""
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    del data["hardware"]["arm"]["joints"]["joint_6"]
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    r = cli("deploy", str(config), "check", *where)
    assert r.returncode == 2, r.stdout + r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert "hardware.arm.joints" in line and "no drive for joint_6" in line, line
    assert "add joint_6: {node_id:" in line, line
    assert r.stdout == "" and not (tmp_path / "cell" / "deploy" / "plan").exists()


def test_a_trajectory_of_another_cell_is_refused_before_anything_connects(
    tmp_path, cli, planned_plate
):
    """A user's --trajectory that does not fit the cell is a bad argument: exit 2, one line,
    at every stage that runs it (check lists it as a ✗ row of its checklist)."""
    config = write_config(tmp_path)
    other = planned_plate / "trajectory.npz"
    for stage in ("run", "commission", "dry-run", "serve"):
        r = cli("deploy", str(config), stage, "--virtual", "--trajectory", str(other))
        assert r.returncode == 2, (stage, r.stdout + r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert "planned for cell" in line, line
        assert manifest(config)["stages"][stage]["result"] == "REFUSED"
    assert not (tmp_path / "cell" / "deploy" / "dry-run" / "virtual_cell").exists()


def test_each_transport_is_checked_by_its_driver_with_advice_that_fits_it(tmp_path):
    """Before connecting: the CAN interface and the PLC's endpoint, one row per device (the
    PLC serving valve and I/O once); the fix is the transport's (nothing leaves the host)."""
    from stack.cli.plan import load_cell
    from stack.hal.checks import CheckContext
    from stack.jobs.deploy.checks import transport_items

    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    data["hardware"]["valve"].update(host="127.0.0.1", port=_free_tcp_port())
    data["hardware"]["io"] = data["hardware"]["valve"]
    remote = f"ws://127.0.0.1:{_free_tcp_port()}/"
    cases = [
        ({"interface": "socketcan", "channel": "can7"}, "no interface can7", "modprobe"),
        ({"interface": "virtual", "channel": "x"}, "reaches this process only", "remote"),
        ({"interface": "udp_multicast", "channel": "239.74.163.20", "port": 43120,
          "allow_off_host": True}, "leaves this machine", "socketcan can0"),
        ({"interface": "remote", "channel": remote}, "cannot open", "python-can-remote"),
    ]  # fmt: skip
    for bus, detail, fix in cases:
        data["hardware"]["arm"]["bus"] = bus
        config.write_text(yaml.safe_dump(data, sort_keys=False))
        can_row, plc_row = transport_items(load_cell(config).devices(), CheckContext())
        assert not can_row.ok and detail in can_row.detail and fix in can_row.fix, can_row
        assert not plc_row.ok and plc_row.name.endswith("reachable") and "cable" in plc_row.fix
    virtual = CheckContext(virtual=True, virtual_cell_command="spraystack virtual-cell c.yaml")
    data["hardware"]["arm"]["bus"] = {"interface": "remote", "channel": "ws://127.0.0.1:0/"}
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    rows = transport_items(load_cell(config).devices(), virtual)
    assert [r.ok for r in rows] == [False, False]
    assert "no virtual cell answered" in rows[0].detail
    assert all(r.fix.startswith("start `spraystack virtual-cell c.yaml` first") for r in rows)


def test_the_line_handshake_is_needed_only_where_the_cell_serves_the_line():
    """The line signals are optional in a register map: `check` names the missing ones, a ✗
    only with deploy.serve."""
    from drivers.modbus_plc.commissioning import line_handshake_item, line_signals_missing
    from drivers.modbus_plc.regmap import Point, RegisterMap, default_map
    from stack.hal.checks import CheckContext

    m = default_map()
    line = {"commands": {"cycle_done": Point(table="coil", address=13),
                         "result_code": Point(table="holding_register", address=14,
                                              type="uint16")},
            "feedback": {"part_present": Point(table="discrete_input", address=14),
                         "cycle_start": Point(table="discrete_input", address=15),
                         "operator_reset": Point(table="discrete_input", address=16)}}  # fmt: skip

    def with_(commands: dict, feedback: dict) -> RegisterMap:
        return RegisterMap(
            commands=m.commands.model_copy(update=commands),
            feedback=m.feedback.model_copy(update=feedback),
        )

    full = with_(line["commands"], line["feedback"])
    lacking = with_({**line["commands"], "cycle_done": None},
                    {**line["feedback"], "cycle_start": None})  # fmt: skip
    assert line_signals_missing(full) == []
    assert line_signals_missing(lacking) == ["cycle_start", "cycle_done"]
    serve, no_serve = CheckContext(line_handshake=True), CheckContext()
    for ctx in (serve, no_serve):
        assert line_handshake_item(full, ctx).ok
    row = line_handshake_item(lacking, serve)
    assert not row.ok and "cycle_start, cycle_done" in row.detail and "register_map" in row.fix
    row = line_handshake_item(lacking, no_serve)
    assert row.ok and "not needed" in row.detail and "cycle_start, cycle_done" in row.detail


@pytest.mark.slow
def test_virtual_cell_killed_mid_stroke_ends_in_a_safe_stop(tmp_path):
    config = write_config(tmp_path)
    vc = VirtualCell(config, tmp_path / "virtual_cell")
    proc = None
    try:
        vc.start()
        r = deploy(config, "check")
        assert r.returncode == 0, r.stdout + r.stderr
        proc = deploy_background(config, "run")
        wait_for_paint(vc, proc)
        vc.proc.kill()  # SIGKILL: no goodbye on the bus or the socket
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        vc.stop()
    assert proc.returncode in (1, 5), out
    step = _stage(config, "run")["steps"][-1]
    text = " ".join([step["stop_reason"], *step["faults"]])
    assert any(w in text for w in ("heartbeat", "TPDO", "PLC", "CAN bus")), text
    assert_logs_complete(Path(_stage(config, "run")["dir"]))


@pytest.mark.slow
def test_serve_stops_on_a_fault_until_operator_reset(cell):
    """A drive faults mid-stroke in cycle 1: result code 1 to the PLC, no cycle starts until
    the operator reset; then cycle 2 is good."""
    cell.request("line", part_present=True, cycle_start=False, operator_reset=False)
    before = cell.request("status")["line"]["cycles_done"]
    proc = deploy_background(cell.config, "serve", "--cycles", "2", "--idle-timeout", "90")
    try:
        deadline = time.monotonic() + 90
        high, flip = False, 0.0
        while cell.request("status")["line"]["cycles_done"] == before:  # start cycle 1
            assert proc.poll() is None and time.monotonic() < deadline
            if time.monotonic() > flip:  # cycle start pulsed until a cycle runs
                high, flip = not high, time.monotonic() + 0.5
                cell.request("line", cycle_start=high)
            if cell.request("status")["plc"]["valve_flowing"]:
                time.sleep(0.3)
                cell.request("fault", kind="drive_fault", joint="joint_2", emcy_code=0x7305)
                break
            time.sleep(0.05)
        while cell.request("status")["line"]["cycles_done"] == before:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        line = cell.request("status")["line"]
        assert line["results"][-1] == 1  # SAFE_STOP reported to the PLC
        cell.request("line", cycle_start=False)
        time.sleep(1.0)
        cell.request("line", cycle_start=True)  # refused: not reset yet
        time.sleep(2.0)
        assert cell.request("status")["line"]["cycles_done"] == before + 1
        assert not cell.request("status")["arm_enabled"]
        cell.request("line", cycle_start=False, operator_reset=True)
        time.sleep(1.0)
        cell.request("line", operator_reset=False)
        high = False
        while proc.poll() is None and time.monotonic() < deadline + 120:
            high = not high
            cell.request("line", cycle_start=high)
            time.sleep(0.5)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        cell.request("line", part_present=False, cycle_start=False, operator_reset=False)
    assert proc.returncode == 1, out
    assert cell.request("status")["line"]["results"][-2:] == [1, 0], out
    serve = _stage(cell.config, "serve")
    assert [c["result_code"] for c in serve["cycles"]] == [1, 0]
    assert "7305" in " ".join(serve["cycles"][0]["steps"][-1]["faults"])


@pytest.mark.slow
def test_fault_from_the_virtual_cell_config(tmp_path):
    """virtual_cell.faults fire at_s after the drives were first enabled: the booth door
    opens mid-program, the PLC de-energises the valve and the stack stops."""
    config = write_config(tmp_path)
    data = yaml.safe_load(config.read_text())
    data["virtual_cell"]["start_q_deg"] = [0, 0, 0, 0, 45, 0]  # the program's start: no move
    data["virtual_cell"]["faults"] = [{"kind": "door_open", "at_s": 6.0}]
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    vc = VirtualCell(config, tmp_path / "virtual_cell")
    try:
        vc.start()
        r = deploy(config, "check")
        assert r.returncode == 0, r.stdout + r.stderr
        r = deploy(config, "run")
        status = vc.request("status")
    finally:
        vc.stop()
    assert r.returncode == 1, r.stdout + r.stderr
    step = _stage(config, "run")["steps"][-1]
    assert step["step"] == "program" and "door" in step["stop_reason"].lower(), step
    assert not status["plc"]["door_closed"] and not status["plc"]["valve_flowing"]
    events = json.loads((tmp_path / "virtual_cell" / "virtual_cell_events.json").read_text())
    assert any(e["event"] == "fault injected" and e["fault"] == "door_open" for e in events)
