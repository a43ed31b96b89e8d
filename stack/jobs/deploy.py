"""`spraystack deploy CELL.yaml STAGE`: what an integrator runs on the day a cell is
commissioned, and then in production.

Stages (docs/deploy.md): ``check`` (machine, network, devices, trajectory: a checklist),
``dry-run`` (the program on the virtual cell, compared with the plan), ``commission``
(reduced-speed move to the start, the program with the valve locked shut at speed overrides,
a valve test at a safe pose), ``run`` (production), ``serve`` (the production-line loop on
the PLC's start / done handshake). Every stage writes into the deployment directory and
updates its ``manifest.json``: versions, hashes of config / trajectory / URDF, the drives'
identities and firmware, the PLC's answers, and what each stage did.

``--virtual`` applies ``virtual_cell.replaces`` to ``hardware:`` (the transports of the
virtual cell); the stages are otherwise the same code path as on the real cell.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import importlib.metadata
import math
import platform
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stack.errors import ConfigError, Exit, SprayStackError
from stack.io import write_json_atomic
from stack.scenario import Scenario
from stack.scenario.sections import DeployOptions


class StageFailed(SprayStackError):
    def __init__(self, code: Exit, text: str):
        super().__init__(text)
        self.code = code


# ====================================================================== the deployment
def _sha256(path: Path) -> str | None:
    p = Path(path)
    if not p.is_file():
        return None
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


PACKAGES = (
    "numpy",
    "scipy",
    "drake",
    "toppra",
    "trimesh",
    "pydantic",
    "python-can",
    "canopen",
    "pymodbus",
    "msgpack",
)


def package_versions() -> dict[str, str | None]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    try:
        out["spray-stack"] = importlib.metadata.version("spray-stack")
    except importlib.metadata.PackageNotFoundError:
        out["spray-stack"] = None
    return out


def _utc() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


@dataclass
class Deployment:
    """One cell config, its target (real or virtual transports) and its deployment
    directory with the manifest."""

    config_path: Path
    cfg: Scenario
    virtual: bool = False
    directory: Path | None = None
    trajectory: Path | None = None
    opts: DeployOptions = field(init=False)

    def __post_init__(self) -> None:
        self.opts = self.cfg.deploy
        self.directory = Path(self.directory or self.opts.directory).resolve()
        if self.trajectory is None and self.opts.trajectory:
            self.trajectory = Path(self.opts.trajectory)
        if self.virtual and self.cfg.virtual_cell is None:
            raise ConfigError(
                "--virtual: the cell config has no virtual_cell: section (its transports)"
            )
        if self.cfg.is_shorthand:
            raise ConfigError("deploy: the cell config needs a hardware: section (a real cell)")

    # ------------------------------------------------------------------ config facts
    def devices(self) -> dict:
        if self.virtual:
            return self.cfg.virtual_hardware().devices()
        return self.cfg.devices()

    @property
    def trajectory_path(self) -> Path:
        return self.trajectory or self.directory / "plan" / "trajectory.npz"

    def robot(self):
        from stack.motion.robot import load_robot_description

        return load_robot_description(self.cfg.robot.robot_yaml())

    def cell_id(self) -> dict:
        return self.cfg.identity()

    def base_pose(self) -> dict:
        return self.cfg.robot.base_pose.as_dict()

    def load_trajectory(self):
        from stack.motion.trajectory import load_trajectory

        return load_trajectory(self.trajectory_path, robot=self.robot(), cell=self.cell_id())

    # ------------------------------------------------------------------ manifest
    @property
    def manifest_path(self) -> Path:
        return self.directory / "manifest.json"

    def manifest(self) -> dict:
        import json

        if self.manifest_path.is_file():
            try:
                return json.loads(self.manifest_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                pass
        return {"stages": {}, "history": []}

    def record(self, stage: str, entry: dict, devices: dict | None = None) -> dict:
        """Merge one stage's outcome into the manifest (atomic write)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        m = self.manifest()
        desc = self.robot()
        m.update(
            {
                "cell": self.cell_id(),
                "target": "virtual cell" if self.virtual else "real cell",
                "config": {"path": str(self.config_path), "sha256": _sha256(self.config_path)},
                "trajectory": {
                    "path": str(self.trajectory_path),
                    "sha256": _sha256(self.trajectory_path),
                },
                "urdf": {"path": str(desc.urdf_path), "sha256": _sha256(desc.urdf_path)},
                "hardware": {role: d.model_dump(mode="json") for role, d in self.devices().items()},
                "versions": package_versions(),
                "host": {"hostname": socket.gethostname(), "platform": platform.platform()},
            }
        )
        if devices:
            m["devices"] = devices
        m.setdefault("stages", {})[stage] = entry
        m.setdefault("history", []).append(
            {"stage": stage, "at": entry.get("finished_utc"), "exit_code": entry.get("exit_code")}
        )
        write_json_atomic(self.manifest_path, m)
        return m


# ====================================================================== check
@dataclass
class Item:
    group: str
    name: str
    ok: bool
    detail: str = ""
    fix: str = ""

    def line(self) -> str:
        mark = "✓" if self.ok else "✗"
        text = f"{mark} {self.group:8s} {self.name}"
        if self.detail:
            text += f": {self.detail}"
        if not self.ok and self.fix:
            text += f"\n      fix: {self.fix}"
        return text

    def to_json(self) -> dict:
        return {"group": self.group, "name": self.name, "ok": self.ok, "detail": self.detail,
                "fix": self.fix}  # fmt: skip


def _realtime_item(required: bool) -> Item:
    from stack.hal.executor import _raise_priority, _restore_priority

    previous = _raise_priority()
    if previous is not None:
        _restore_priority(previous)
        return Item("machine", "real-time scheduling", True, "SCHED_FIFO available")
    try:
        import resource

        rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    except (ImportError, AttributeError, OSError):
        rtprio = None
    why = f"SCHED_FIFO refused (RLIMIT_RTPRIO {rtprio})"
    if not required:
        return Item("machine", "real-time scheduling", True, f"{why}; optional in this config")
    return Item(
        "machine",
        "real-time scheduling",
        False,
        why,
        "run on a PREEMPT_RT kernel and allow it: /etc/security/limits.d/99-spraystack.conf "
        "'@spraystack - rtprio 80' (or setcap cap_sys_nice=ep on the interpreter)",
    )


def _ip_link(name: str) -> dict | None:
    import json

    try:
        out = subprocess.run(
            ["ip", "-details", "-json", "link", "show", name],
            capture_output=True,
            text=True,
            timeout=5,
        )
        data = json.loads(out.stdout)
        return data[0] if data else None
    except (OSError, ValueError, subprocess.SubprocessError, IndexError):
        return None


def _can_items(bus) -> list[Item]:
    """The CAN interface the arm's driver will open."""
    iface, channel, bitrate = bus.interface, str(bus.channel), bus.bitrate
    name = f"CAN {iface}:{channel}"
    if iface == "socketcan":
        sys_dir = Path("/sys/class/net") / channel
        if not sys_dir.exists():
            return [Item("machine", name, False, f"no interface {channel} in /sys/class/net",
                         "load the adapter's driver (modprobe gs_usb / peak_usb / ...) and "
                         "check `ip link`")]  # fmt: skip
        items = []
        state = (
            (sys_dir / "operstate").read_text().strip() if (sys_dir / "operstate").exists() else "?"
        )
        flags = int((sys_dir / "flags").read_text(), 16) if (sys_dir / "flags").exists() else 0
        up = bool(flags & 0x1)
        bring_up = f"sudo ip link set {channel} up type can bitrate {bitrate}"
        items.append(Item("machine", f"{name} up", up, f"operstate {state}", bring_up))
        info = _ip_link(channel) or {}
        rate = info.get("linkinfo", {}).get("info_data", {}).get("bittiming", {}).get("bitrate")
        items.append(
            Item(
                "machine",
                f"{name} bitrate",
                rate == bitrate,
                f"{rate} bit/s (config {bitrate})" if rate else "bit timing not readable",
                f"sudo ip link set {channel} down; {bring_up}",
            )  # fmt: skip
        )
        return items
    if iface == "virtual":
        return [Item("machine", name, False, "python-can's virtual bus reaches this process only",
                     "name the real interface (socketcan ...) or the virtual cell's "
                     "(udp_multicast) in the config")]  # fmt: skip
    if iface == "udp_multicast":
        try:
            import msgpack  # noqa: F401
        except ImportError:
            return [Item("machine", name, False, "python-can udp_multicast needs msgpack",
                         "pip install msgpack")]  # fmt: skip
    import can

    try:
        b = can.Bus(interface=iface, channel=bus.channel, **_bus_extra(bus))
        b.shutdown()
    except Exception as exc:  # python-can backends raise their own kinds
        return [
            Item(
                "machine",
                name,
                False,
                f"cannot open: {str(exc).splitlines()[0]}",
                "check the adapter, its driver and permissions (group dialout / plugdev)",
            )
        ]
    return [Item("machine", name, True, "opens")]


def _bus_extra(bus) -> dict:
    extra = bus.model_dump(exclude={"interface", "channel"})
    if bus.interface in ("udp_multicast", "virtual"):
        extra.pop("bitrate", None)
    return extra


def _plc_reach_item(opt) -> Item:
    name = f"PLC {opt.host}:{opt.port}"
    t0 = time.perf_counter()
    try:
        with socket.create_connection((opt.host, opt.port), timeout=max(opt.timeout_s, 1.0)):
            pass
    except OSError as exc:
        return Item("network", f"{name} reachable", False, str(exc),
                    "check the cable / switch, the PLC's IP address and that its Modbus TCP "
                    "server is enabled (ping, then nc -z HOST PORT)")  # fmt: skip
    ms = (time.perf_counter() - t0) * 1e3
    return Item("network", f"{name} reachable", True, f"TCP connect {ms:.1f} ms")


def check(dep: Deployment, plan_if_missing: bool = True) -> tuple[list[Item], dict]:
    """Every check in order; returns the items and the device facts for the manifest.
    Nothing is enabled and nothing moves: drives are configured (NMT, SDO) and left
    disabled, the PLC is read (and sent its heartbeat), the valve stays shut."""
    items: list[Item] = []
    facts: dict = {}
    opts = dep.opts
    v = package_versions()
    items.append(Item("machine", "Python", sys.version_info >= (3, 11), v["python"],
                      "install Python 3.11 or newer"))  # fmt: skip
    missing = [n for n in ("numpy", "drake", "toppra", "python-can", "canopen", "pymodbus")
               if v.get(n) is None]  # fmt: skip
    items.append(Item("machine", "packages", not missing,
                      ", ".join(f"{k} {v[k]}" for k in PACKAGES if v.get(k)) if not missing
                      else f"missing {', '.join(missing)}", "pip install spray-stack"))  # fmt: skip
    items.append(_realtime_item(opts.realtime_scheduling == "required"))
    try:
        dep.directory.mkdir(parents=True, exist_ok=True)
        probe = dep.directory / ".write-test"
        probe.write_text("ok")
        probe.unlink()
        items.append(Item("machine", "deployment directory", True, f"{dep.directory} writable"))
    except OSError as exc:
        items.append(Item("machine", "deployment directory", False, str(exc),
                          "choose a writable --dir"))  # fmt: skip
    devices = dep.devices()
    arm, valve = devices["arm"], devices["valve"]
    if arm.driver == "canopen-402":
        items += _can_items(arm.bus)
    if valve.driver == "modbus-plc" and valve.transport != "rtu":
        items.append(_plc_reach_item(valve))

    # the trajectory first: the drives' context wants its start
    traj = None
    try:
        stale = None
        if dep.trajectory is None and dep.trajectory_path.is_file():
            try:
                dep.load_trajectory()
            except SprayStackError as exc:  # our own plan, for an earlier config: plan again
                stale = str(exc).splitlines()[0]
        if (
            (stale or not dep.trajectory_path.is_file())
            and plan_if_missing
            and dep.trajectory is None
        ):
            from stack.jobs.plan import plan_cell, write_plan_outputs

            plan = plan_cell(dep.cfg)
            (dep.directory / "plan").mkdir(parents=True, exist_ok=True)
            write_plan_outputs(plan, dep.directory / "plan")
            how = "planned now" + (" (the earlier plan was for another config)" if stale else "")
        else:
            how = "found"
        traj = dep.load_trajectory()
        items.append(Item("program", "trajectory", True,
                          f"{how}: {dep.trajectory_path} ({traj.duration_s:.1f} s, "
                          f"{len(traj.valve_events) // 2} strokes) for {traj.robot.name} in "
                          f"cell {traj.cell.get('name')}"))  # fmt: skip
    except SprayStackError as exc:
        items.append(Item("program", "trajectory", False, str(exc).splitlines()[0],
                          f"re-plan: spraystack plan {dep.config_path} --out "
                          f"{dep.directory / 'plan'}"))  # fmt: skip

    items += _device_items(dep, devices, traj, facts)
    return items, facts


def _device_items(dep: Deployment, devices: dict, traj, facts: dict) -> list[Item]:
    from stack.hal.interfaces import DriverContext
    from stack.hal.registry import build_cell

    items: list[Item] = []
    desc = dep.robot()
    context = DriverContext(
        robot=desc,
        control_period_s=traj.control_period_s if traj is not None else 0.004,
        base_pose=dep.base_pose(),
        cell_id=dep.cell_id(),
        initial_q=None if traj is None else traj.q[0],
        log_dir=None,
        simulated_time=False,
        replay=False,
    )
    try:
        cell = build_cell(devices, context)
    except SprayStackError as exc:
        fix = f"correct the hardware: section of {dep.config_path.name} (the key is named above)"
        return [Item("devices", "cell", False, str(exc).splitlines()[0], fix)]
    try:
        for driver in cell.drivers:
            r = driver.configure()
            label = {"canopen-402": "drives", "modbus-plc": "PLC"}.get(driver.name, driver.name)
            if not r:
                items.append(Item("devices", f"{label} answer", False, r.error,
                                  _fix_for(driver.name)))  # fmt: skip
                continue
            if driver.name == "canopen-402":
                items += _drive_items(driver, facts)
            elif driver.name == "modbus-plc":
                items += _plc_items(driver, dep.opts, facts)
    finally:
        cell.close()
    return items


def _fix_for(driver: str) -> str:
    if driver == "canopen-402":
        return ("check drive power, node ids (hardware.arm.joints), bitrate, wiring and "
                "120 Ω termination; `candump` must show each node's heartbeat")  # fmt: skip
    if driver == "modbus-plc":
        return "check the PLC's address, device id and that its program serves the register map"
    return "see the driver's documentation"


def _sdo(node, index: int, sub: int) -> bytes:
    return node.sdo.upload(index, sub)


def _drive_items(be, facts: dict) -> list[Item]:
    """Identity (0x1018), name (0x1008) and firmware (0x100A) of each drive, its PDO mapping
    (read back by the driver's configure) and its limits against the robot description."""
    import struct

    m = be.master
    items = []
    drives = []
    for j, node in zip(m.joints, m.nodes, strict=True):
        ident = {}
        try:
            for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"),
                             (4, "serial")):  # fmt: skip
                ident[key] = struct.unpack("<I", _sdo(node, 0x1018, sub)[:4])[0]
            for index, key in ((0x1008, "device_name"), (0x100A, "firmware")):
                try:
                    ident[key] = _sdo(node, index, 0).decode("latin-1").rstrip("\x00")
                except Exception as exc:  # optional objects: a drive may not have them
                    ident[key] = f"not readable ({type(exc).__name__})"
            lo = struct.unpack("<i", _sdo(node, 0x607D, 1)[:4])[0]
            hi = struct.unpack("<i", _sdo(node, 0x607D, 2)[:4])[0]
            vmax = struct.unpack("<I", _sdo(node, 0x607F, 0)[:4])[0]
        except Exception as exc:  # an SDO that times out or is aborted
            items.append(Item("devices", f"{j.label} identity", False, str(exc), _fix_for(be.name)))
            continue
        drives.append({"joint": j.name, "node_id": j.node_id, **ident})
        items.append(
            Item(
                "devices",
                f"{j.label} identity",
                True,
                f"vendor 0x{ident['vendor_id']:08X} product 0x{ident['product_code']:08X} "
                f"rev 0x{ident['revision']:08X} serial {ident['serial']}, "
                f"firmware {ident['firmware']}",
            )  # fmt: skip
        )
        want_lo, want_hi = sorted((j.to_counts(j.lower), j.to_counts(j.upper)))
        want_v = int(round(be.options.velocity_margin * j.velocity * j.counts_per_rad))
        ok = abs(lo - want_lo) <= 1 and abs(hi - want_hi) <= 1 and abs(vmax - want_v) <= 1
        items.append(
            Item(
                "devices",
                f"{j.label} limits",
                ok,
                f"0x607D [{j.to_rad(lo if j.sign > 0 else hi):+.3f}, "
                f"{j.to_rad(hi if j.sign > 0 else lo):+.3f}] rad, 0x607F "
                f"{vmax / j.counts_per_rad:.3f} rad/s (robot: [{j.lower:+.3f}, {j.upper:+.3f}], "
                f"{j.velocity:.3f} × {be.options.velocity_margin})",
                "the drive keeps other limits than the robot description: check its "
                "parameter set / write protection",
            )  # fmt: skip
        )
    if drives:
        items.append(Item("devices", "PDO mapping", True,
                          f"{len(drives)} drives: RPDO1 0x6040+0x607A"
                          f"{', RPDO2 0x60B1' if be.options.velocity_feedforward else ''}, "
                          f"TPDO1 0x6041+0x6064"
                          f"{', TPDO2 0x606C' if be.options.velocity_feedforward else ''} "
                          "written and read back, transmission type 1 (every SYNC)"))  # fmt: skip
    facts["drives"] = drives
    facts["can_bus_load_worst_case"] = m.bus_load
    return items


def _plc_items(be, opts: DeployOptions, facts: dict) -> list[Item]:
    import numpy as np

    items = [Item("devices", "PLC register map", True,
                  f"every mapped address answered ({len(be.options.register_map.points())} "
                  f"signals)")]  # fmt: skip
    rtt = np.asarray(be.configure_round_trip_s) * 1e3
    p50, p99 = (
        (float(np.percentile(rtt, 50)), float(np.percentile(rtt, 99))) if len(rtt) else (0, 0)
    )
    items.append(
        Item(
            "network",
            "PLC round trip",
            p99 <= opts.rtt_max_ms,
            f"p50 {p50:.2f} ms, p99 {p99:.2f} ms over {len(rtt)} requests "
            f"(limit {opts.rtt_max_ms:g} ms)",
            "a dedicated cell network, no switch between PC and PLC that buffers",
        )
    )
    time.sleep(max(0.1, 3 * be.period_s))  # a few exchanges: the heartbeat makes it ready
    values = dict(be.worker.snapshot.values)
    io = be.io.read()
    facts["plc"] = {
        "endpoint": be.link.opt.endpoint(),
        "answers": {k: (bool(v) if isinstance(v, bool) else float(v)) for k, v in values.items()},
        "round_trip_ms": {"p50": p50, "p99": p99, "n": int(len(rtt))},
        "watchdog_s": be.watchdog_s,
    }
    items.append(Item("cell", "E-stop chain closed", not io.estop_pressed,
                      "closed" if not io.estop_pressed else "open (E-stop pressed?)",
                      "release every E-stop and reset the safety relay"))  # fmt: skip
    items.append(
        Item(
            "cell",
            "door closed",
            io.door_closed,
            "closed" if io.door_closed else "open",
            "close the booth door",
        )
    )
    pressure = values.get("paint_pressure")
    items.append(Item("cell", "paint pressure", io.paint_pressure_ok,
                      f"{pressure:.2f} (minimum {be.options.paint_pressure_min})"
                      if pressure is not None else "not mapped",
                      "open the paint supply / check the pump"))  # fmt: skip
    ready = bool(values.get("plc_ready", False))
    items.append(
        Item(
            "cell",
            "PLC ready",
            ready,
            f"plc_ready {ready}, fault code {int(values.get('fault_code', 0) or 0)}",
            "the PLC program must see the heartbeat (docs/plc.md) and have no fault",
        )
    )
    fb, cmd = be.options.register_map.feedback, be.options.register_map.commands
    lacking = [n for n in ("part_present", "cycle_start", "operator_reset")
               if getattr(fb, n) is None] + [n for n in ("cycle_done", "result_code")
                                             if getattr(cmd, n) is None]  # fmt: skip
    items.append(
        Item(
            "cell",
            "line handshake mapped",
            not lacking,
            "part_present, cycle_start, operator_reset, cycle_done, result_code"
            if not lacking
            else f"register map lacks {', '.join(lacking)}",
            "add them to register_map (docs/deploy.md, the PLC contract)",
        )
    )
    return items


# ====================================================================== motion helpers
def reduced_speed_move(model, desc, q0, q1, period_s: float, tcp_mm_s: float,
                       joint_fraction: float, like) -> object | None:  # fmt: skip
    """A cosine-profile joint move q0 → q1 whose TCP speed stays ≤ ``tcp_mm_s`` and whose
    joint speeds stay ≤ ``joint_fraction`` × their limits; a TrajectoryFile with the valve
    shut throughout (None when already there)."""
    from stack.motion.trajectory import TrajectoryFile

    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dq = q1 - q0
    if np.max(np.abs(dq)) < 1e-5:
        return None
    vmax = np.asarray(desc.velocity_limits, float) * joint_fraction
    amax = np.asarray(desc.acceleration_limits, float) * joint_fraction
    t_joint = float(np.max(np.abs(dq) * math.pi / (2 * vmax)))
    t_acc = float(np.max(np.sqrt(np.abs(dq) * math.pi**2 / (2 * amax))))
    s = np.linspace(0.0, 1.0, 201)
    pts, _ = model.tcp_points_axes(q0 + np.outer(0.5 * (1 - np.cos(math.pi * s)), dq))
    dp_ds = np.linalg.norm(np.diff(pts, axis=0), axis=1).max() * (len(s) - 1)
    # peak of ds/dt is pi / (2 T): keep |dp/ds| * that under 90 % of the limit
    t_tcp = dp_ds * math.pi / 2 / (0.9 * tcp_mm_s * 1e-3)
    duration = max(t_joint, t_acc, t_tcp, 0.2)
    n = int(math.ceil(duration / period_s))
    T = n * period_s
    t = np.arange(n + 1) * period_s
    tau = t / T
    q = q0 + np.outer(0.5 * (1 - np.cos(math.pi * tau)), dq)
    qd = np.outer(0.5 * math.pi / T * np.sin(math.pi * tau), dq)
    q[-1] = q1
    _, vel = model.tcp_motion(q, qd)
    speed = float(np.linalg.norm(vel, axis=1).max() * 1e3)
    return TrajectoryFile(
        robot=like.robot,
        joint_names=like.joint_names,
        control_period_s=period_s,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=np.zeros(len(t), bool),
        valve_events=[],
        cell=dict(like.cell),
        planning={"kind": "reduced-speed move", "max_tcp_speed_mm_s": speed},
        valve_delays=like.valve_delays,
    )


def time_scaled(traj, fraction: float, lock_valve: bool):
    """The program at ``fraction`` of its speed: a uniform time scaling (t' = t / fraction,
    q'(t') = q(t' · fraction), q̇' = fraction · q̇), valve events scaled with it. With
    ``lock_valve`` the events are kept in ``planning['locked_valve_events']`` only: the
    executor sends no open command at all."""
    from stack.motion.trajectory import TrajectoryFile, ValveEvent

    dt = traj.control_period_s
    T = traj.duration_s / fraction
    n = int(math.ceil(T / dt - 1e-9))
    t = np.arange(n + 1) * dt
    src = np.minimum(t * fraction, traj.duration_s)
    q = np.column_stack([np.interp(src, traj.time_s, traj.q[:, j]) for j in range(traj.q.shape[1])])
    qd = fraction * np.column_stack(
        [np.interp(src, traj.time_s, traj.qd[:, j]) for j in range(traj.qd.shape[1])]
    )
    q[-1], qd[-1] = traj.q[-1], 0.0 * traj.qd[-1]
    events = [
        ValveEvent(e.time_s / fraction, e.open, e.stroke, e.paint_edge_time_s / fraction)
        for e in traj.valve_events
    ]
    valve = np.zeros(len(t), bool)
    for a, b in zip(events[::2], events[1::2], strict=False):
        valve[(t >= a.time_s) & (t < b.time_s)] = True
    planning = {**traj.planning, "speed_override": fraction}
    if lock_valve:
        planning["locked_valve_events"] = [e.to_dict() for e in events]
        events, valve = [], np.zeros(len(t), bool)
    return TrajectoryFile(
        robot=traj.robot,
        joint_names=traj.joint_names,
        control_period_s=dt,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=valve,
        valve_events=events,
        cell=dict(traj.cell),
        planning=planning,
        valve_delays=traj.valve_delays,
    )


def valve_test_program(like, q, open_s: float):
    """Stand still at ``q``; open the valve for ``open_s`` and close it again."""
    from stack.motion.trajectory import TrajectoryFile, ValveEvent

    dt = like.control_period_s
    d = like.valve_delays
    t_open = 0.2
    t_close = t_open + open_s
    T = t_close + d.close_s + 0.3
    n = int(math.ceil(T / dt))
    t = np.arange(n + 1) * dt
    valve = (t >= t_open) & (t < t_close)
    return TrajectoryFile(
        robot=like.robot,
        joint_names=like.joint_names,
        control_period_s=dt,
        time_s=t,
        q=np.tile(np.asarray(q, float), (len(t), 1)),
        qd=np.zeros((len(t), len(q))),
        valve_open=valve,
        valve_events=[
            ValveEvent(t_open, True, 0, t_open + d.open_s),
            ValveEvent(t_close, False, 0, t_close + d.close_s),
        ],  # fmt: skip
        cell=dict(like.cell),
        planning={"kind": "valve test", "open_s": open_s},
        valve_delays=d,
    )


# ====================================================================== a live cell
@dataclass
class StepResult:
    name: str
    summary: object
    out: Path
    started: bool
    extra: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> Exit:
        return Exit.of_program(self.summary) if self.started else Exit.NOT_READY

    def to_json(self) -> dict:
        s = self.summary
        return {
            "step": self.name,
            "dir": str(self.out),
            "exit_code": int(self.exit_code),
            "result": self.exit_code.name,
            "completed": bool(s.completed) if s else False,
            "stop_reason": s.stop_reason if s else self.extra.get("refused"),
            "faults": list(s.faults) if s else [],
            "final_valve_open": bool(s.final_valve_open) if s else None,
            "final_arm_enabled": bool(s.final_arm_enabled) if s else None,
            "cycles": s.cycles if s else 0,
            "valve_commanded_open_s": s.valve_commanded_open_s if s else 0.0,
            "valve_reported_open_s": s.valve_reported_open_s if s else 0.0,
            "valve_planned_open_s": s.valve_planned_open_s if s else 0.0,
            "max_following_error_rad": list(s.max_following_error_rad) if s else [],
            "late_cycles": s.late_cycles if s else 0,
            **self.extra,
        }


class CellSession:
    """The real drivers, configured and activated once, running one program after another
    (real time). ``log_dir`` receives the drivers' own files (bus trace)."""

    def __init__(self, dep: Deployment, like, log_dir: Path):
        from stack.hal.builder import CellNotReady, active_cell
        from stack.hal.interfaces import DriverContext
        from stack.motion.robot import build_robot_model

        self.dep = dep
        self.like = like
        self.desc = dep.robot()
        log_dir.mkdir(parents=True, exist_ok=True)
        self.context = DriverContext(
            robot=self.desc,
            control_period_s=like.control_period_s,
            base_pose=dep.base_pose(),
            cell_id=dep.cell_id(),
            initial_q=like.q[0],
            log_dir=log_dir,
            simulated_time=False,
            replay=False,
        )
        self.model = build_robot_model(self.desc, base_pose=dep.base_pose())
        self._open = contextlib.ExitStack()
        try:
            self.cell = self._open.enter_context(active_cell(dep.devices(), self.context))
        except CellNotReady as exc:
            raise StageFailed(Exit.NOT_READY, str(exc)) from None

    def measured_q(self) -> np.ndarray:
        return np.asarray(self.cell.arm.read(None, self.like.control_period_s).positions, float)

    def plc(self):
        for d in self.cell.drivers:
            if d.name == "modbus-plc":
                return d
        return None

    def recover(self) -> str | None:
        """After a fault: the drivers' fault reset, then deactivate / activate again (the
        drives walk their state machine anew, fault reset included); a reason if it fails."""
        from stack.hal.interfaces import Lifecycle

        cell = self.cell
        steps = [cell.reset]
        if cell.state is Lifecycle.ACTIVE:
            steps.append(cell.deactivate)
        steps.append(cell.activate)
        for step in steps:
            r = step()
            if not r:
                return r.error
        return None

    def move_then_run(self, traj, out: Path, steps: list, printer=None) -> StepResult | None:
        """Move to the program's start (if not there), then run it unless the move failed;
        every step goes into ``steps`` (and to ``printer``). The program's result, or None
        when it was not run."""
        r = self.move_to("move to start", traj.q[0], out / "move_to_start")
        if r is not None:
            steps.append(r)
            if printer:
                printer(_step_line(r))
            if r.exit_code != Exit.OK:
                return None
        r = self.execute("program", traj, out)
        steps.append(r)
        if printer:
            printer(_step_line(r))
        return r

    def execute(self, name: str, traj, out: Path, realtime: bool = True) -> StepResult:
        from stack.hal.executor import Executor, PreflightError

        out.mkdir(parents=True, exist_ok=True)
        opts = self.dep.cfg.executor
        ex = Executor(self.cell, traj, opts, out, realtime=realtime, approach=False)
        try:
            summary = ex.run()
        except PreflightError as exc:
            return StepResult(name, None, out, False, {"refused": str(exc)})
        result = StepResult(name, summary, out, ex.started)
        write_json_atomic(
            out / "step.json", {**result.to_json(), "planning": _jsonable(traj.planning)}
        )
        return result

    def move_to(self, name: str, q_target, out: Path) -> StepResult | None:
        """Reduced-speed move from where the arm is to ``q_target`` (None when there),
        refused when its swept path comes closer to the part than the planner allows."""
        from stack.motion.kinematics import swept_clearance

        o = self.dep.opts
        move = reduced_speed_move(self.model, self.desc, self.measured_q(), q_target,
                                  self.like.control_period_s, o.reduced_speed_mm_s,
                                  o.reduced_speed_joint_fraction, self.like)  # fmt: skip
        if move is None:
            return None
        need = self.dep.cfg.planner.swept_clearance_m
        c = swept_clearance(self.model, move.time_s, move.q, required_m=need)
        if c.min_clearance_m is not None and c.min_clearance_m < need:
            raise StageFailed(Exit.NOT_READY,
                              f"{name}: the reduced-speed move brings {c.pair[0]} within "
                              f"{c.min_clearance_m * 1e3:.0f} mm of {c.pair[1]}; jog the robot "
                              "clear of the part first")  # fmt: skip
        r = self.execute(name, move, out)
        r.extra["max_tcp_speed_mm_s"] = move.planning["max_tcp_speed_mm_s"]
        return r

    def report(self) -> dict:
        try:
            return self.cell.run_report()
        except Exception as exc:  # a report must not hide the run's own outcome
            return {"error": str(exc)}

    def close(self) -> None:
        """End the program (valve closed, air off, drives disabled), then close the cell."""
        self._open.close()


def _jsonable(obj):
    from stack.motion.trajectory import _jsonable as j

    return j(obj)


def _stage_dir(dep: Deployment, stage: str) -> Path:
    """``<deployment>/<stage>``; an earlier one of the same stage moves to ``<stage>.<n>``."""
    out = dep.directory / stage
    if out.exists():
        n = 1
        while (dep.directory / f"{stage}.{n}").exists():
            n += 1
        out.rename(dep.directory / f"{stage}.{n}")
    out.mkdir(parents=True)
    return out


# ====================================================================== the stages
def stage_check(dep: Deployment, printer=print) -> int:
    started = _utc()
    items, facts = check(dep)
    for item in items:
        printer(item.line())
    bad = [i for i in items if not i.ok]
    printer(f"{len(items) - len(bad)}/{len(items)} checks passed" + ("" if not bad else
            f"; {len(bad)} to fix"))  # fmt: skip
    code = Exit.OK if not bad else Exit.CHECK_FAILED
    dep.record("check", {"started_utc": started, "finished_utc": _utc(), "ok": not bad,
                         "exit_code": int(code), "items": [i.to_json() for i in items]},
               devices=facts)  # fmt: skip
    return int(code)


def _program(dep: Deployment):
    try:
        return dep.load_trajectory()
    except SprayStackError as exc:
        raise StageFailed(Exit.NOT_READY, f"{exc} (run `deploy check` first: it plans)") from None


def _finish(dep: Deployment, stage: str, started: str, steps: list[StepResult], out: Path,
            session: CellSession | None, extra: dict | None = None) -> int:  # fmt: skip
    code = Exit.OK
    for s in steps:
        if s.exit_code != Exit.OK:
            code = s.exit_code
            break
    entry = {
        "started_utc": started,
        "finished_utc": _utc(),
        "ok": code == Exit.OK,
        "exit_code": int(code),
        "result": code.name,
        "dir": str(out),
        "steps": [s.to_json() for s in steps],
        **(extra or {}),
    }
    if session is not None:
        entry["drivers"] = session.report()
    write_json_atomic(out / f"{stage}.json", entry)
    dep.record(stage, entry)
    return int(code)


def stage_run(dep: Deployment, printer=print) -> int:
    """Production: reduced-speed move to the start if the arm is not there, then the program
    with the valve; ``run.json`` in ``<dir>/run``."""
    started = _utc()
    traj = _program(dep)
    out = _stage_dir(dep, "run")
    steps: list[StepResult] = []
    session = CellSession(dep, traj, out)
    try:
        session.move_then_run(traj, out, steps, printer)
    finally:
        code = _finish(dep, "run", started, steps, out, session)
        session.close()
    return code


def _step_line(r: StepResult) -> str:
    s = r.summary
    if s is None:
        return f"{r.name:22s} REFUSED: {r.extra.get('refused')}"
    state = "completed" if s.completed else f"SAFE STOP: {s.stop_reason}"
    extra = ""
    if "max_tcp_speed_mm_s" in r.extra:
        extra = f", TCP ≤ {r.extra['max_tcp_speed_mm_s']:.0f} mm/s"
    return (f"{r.name:22s} {state} ({s.cycles} cycles, {s.duration_s:.1f} s{extra}, valve "
            f"open {s.valve_reported_open_s:.2f} s reported) → exit {int(r.exit_code)} "
            f"{r.exit_code.name}")  # fmt: skip


def stage_commission(dep: Deployment, confirm, printer=print) -> int:
    """Step by step, each after ``confirm(text) -> bool``: reduced-speed move to the start;
    the program with the valve locked shut at each speed override; a valve test at the safe
    pose."""
    started = _utc()
    traj = _program(dep)
    o = dep.opts
    out = _stage_dir(dep, "commission")
    steps: list[StepResult] = []
    declined: str | None = None
    session = CellSession(dep, traj, out)

    def step(text: str, fn) -> bool:
        nonlocal declined
        if declined is not None:
            return False
        if not confirm(text):
            declined = text
            printer(f"{text}: declined by the operator; commissioning stops here")
            return False
        r = fn()
        if r is None:
            printer(f"{text}: already there")
            return True
        steps.append(r)
        printer(_step_line(r))
        return r.exit_code == Exit.OK

    try:
        ok = step(
            f"move to the start at ≤ {o.reduced_speed_mm_s:g} mm/s",
            lambda: session.move_to("move to start", traj.q[0], out / "move_to_start"),
        )
        for pct in o.speed_overrides_pct:
            if not ok:
                break
            scaled = time_scaled(traj, pct / 100.0, lock_valve=True)
            name = f"program {pct:g} % valve locked"
            tag = f"program_{pct:g}pct"

            def run_scaled(scaled=scaled, name=name, tag=tag, pct=pct):
                r0 = session.move_to("back to start", traj.q[0], out / f"{tag}_to_start")
                if r0 is not None and r0.exit_code != Exit.OK:
                    return r0
                r = session.execute(name, scaled, out / tag)
                r.extra["speed_override_pct"] = pct
                r.extra["duration_s"] = scaled.duration_s
                if r.summary is not None and r.summary.valve_commanded_open_s > 0:
                    r.summary.faults.append("valve commanded open while locked")
                    r.summary.completed = False
                return r

            ok = step(f"{name} ({scaled.duration_s:.1f} s)", run_scaled)
        safe = np.radians(o.valve_test.q_deg) if o.valve_test.q_deg else traj.q[0]
        if ok:
            ok = step(
                "move to the valve-test pose",
                lambda: session.move_to("to valve-test pose", safe, out / "to_valve_test"),
            )
        if ok:
            test = valve_test_program(traj, safe, o.valve_test.open_s)
            ok = step(
                f"valve test: open {o.valve_test.open_s:g} s at the safe pose",
                lambda: session.execute("valve test", test, out / "valve_test"),
            )
    finally:
        code = _finish(
            dep,
            "commission",
            started,
            steps,
            out,
            session,
            {"declined": declined, "speed_overrides_pct": o.speed_overrides_pct},
        )
        session.close()
    if declined is not None and code == Exit.OK:
        return int(Exit.INTERRUPTED)
    return code


# ---------------------------------------------------------------------- dry-run
def _virtual_port(dep: Deployment) -> int:
    return dep.cfg.virtual_cell.control_port


def _virtual_alive(port: int) -> bool:
    from drivers.virtual_cell.control import request

    try:
        request(port, "status", timeout_s=1.0)
        return True
    except (OSError, SprayStackError, ValueError):
        return False


def start_virtual_cell(config_path: Path, out: Path, port: int, timeout_s: float = 120.0):
    """``spraystack virtual-cell`` as a subprocess; returns it once its control port answers."""
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "virtual_cell.stdout", "w", encoding="utf-8")
    proc = subprocess.Popen(
        [sys.executable, "-m", "stack.cli", "virtual-cell", str(config_path), "--out", str(out)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.close()
            raise StageFailed(
                Exit.NOT_READY,
                "virtual cell exited at start: "
                + (out / "virtual_cell.stdout").read_text()[-300:].strip(),
            )
        if port and _virtual_alive(port):
            return proc
        time.sleep(0.2)
    proc.terminate()
    raise StageFailed(Exit.NOT_READY, f"virtual cell not answering on port {port}")


def stage_dry_run(dep: Deployment, printer=print) -> int:
    """The program on the virtual cell (started here unless one answers on its control port),
    then the film the virtual cell laid, the tracking and the valve timing against the plan."""
    from drivers.virtual_cell.control import request

    if not dep.virtual:
        dep = Deployment(dep.config_path, dep.cfg, True, dep.directory, dep.trajectory)
    started = _utc()
    traj = _program(dep)
    port = _virtual_port(dep)
    out = _stage_dir(dep, "dry-run")
    proc = None
    if not _virtual_alive(port):
        printer(f"dry-run: starting the virtual cell (control port {port})")
        proc = start_virtual_cell(dep.config_path, out / "virtual_cell", port)
    steps: list[StepResult] = []
    comparison: dict = {}
    try:
        request(port, "film_reset")
        session = CellSession(dep, traj, out)
        try:
            r = session.move_then_run(traj, out, steps, printer)
            if r is not None:
                film = request(port, "film", path=str(out / "film_virtual.npz"))
                comparison = _compare(dep, traj, r, out / "film_virtual.npz", film)
        finally:
            code = _finish(dep, "dry-run", started, steps, out, session,
                           {"comparison": comparison})  # fmt: skip
            session.close()
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
    for line in comparison.get("lines", []):
        printer(line)
    if code == Exit.OK and comparison.get("disagree"):
        printer("dry-run: FAILED: the virtual cell disagrees with the plan: "
                + "; ".join(comparison["disagree"]))  # fmt: skip
        code = int(Exit.MISMATCH)
        m = dep.manifest()
        m["stages"]["dry-run"].update({"exit_code": code, "ok": False, "result": "MISMATCH"})
        write_json_atomic(dep.manifest_path, m)
    return int(code)


def _compare(dep: Deployment, traj, r: StepResult, film_path: Path, film_stats: dict) -> dict:
    """Film (virtual cell vs plan, at the same points), tracking and valve time."""
    from stack.jobs.paths import check_coating, plan_paths
    from stack.jobs.plan import planned_spray_program
    from stack.motion.robot import build_robot_model

    cfg = dep.cfg
    paths = plan_paths(cfg)
    model = build_robot_model(dep.robot(), base_pose=dep.base_pose(),
                              workpiece=paths.workpiece.mesh)  # fmt: skip
    program = planned_spray_program(
        model, traj.time_s, traj.q, traj.valve_events, traj.valve_delays
    )
    c = check_coating(paths, program)  # the plan's prediction at the virtual cell's points
    planned = np.concatenate([c.vertex_film_um, c.sample_film_um])
    got = np.load(film_path)["film_um"]
    out: dict = {"disagree": [], "lines": []}
    if got.shape != planned.shape:
        out["disagree"].append(f"film has {got.shape} points, the plan {planned.shape}")
        return out
    diff = got - planned
    tol = cfg.paint.tolerance_um
    # a point may differ by the paint's tolerance band (valve events reach the gun with the
    # link's latency), the film as a whole by a tenth of it
    film_ok = float(np.abs(diff).max()) <= tol and abs(float(diff.mean())) <= 0.1 * tol
    out["film_um"] = {"max_abs_difference": float(np.abs(diff).max()),
                      "mean_difference": float(diff.mean()), "limit": tol,
                      "mean_limit": 0.1 * tol,
                      "virtual": film_stats.get("samples"),
                      "planned_mean": float(planned.mean())}  # fmt: skip
    s = r.summary
    fe_max = float(max(s.max_following_error_rad)) if s.max_following_error_rad else 0.0
    fe = _rms_following_error(r.out / "execution_log.csv", traj.joint_names)
    fe_limit = math.radians(cfg.executor.following_error_deg) / 4
    valve_diff = abs(s.valve_reported_open_s - s.valve_planned_open_s)
    valve_limit = 2 * (traj.valve_delays.open_s + traj.valve_delays.close_s) + 0.05
    out["tracking"] = {"rms_following_error_rad": fe, "limit_rad": fe_limit,
                       "max_following_error_rad": fe_max}  # fmt: skip
    out["valve_open_s"] = {"planned": s.valve_planned_open_s, "reported": s.valve_reported_open_s,
                           "difference": valve_diff, "limit": valve_limit}  # fmt: skip
    if not film_ok:
        out["disagree"].append(f"film differs by up to {np.abs(diff).max():.1f} µm, "
                               f"{diff.mean():+.1f} µm on average (limits {tol:g} µm, "
                               f"{0.1 * tol:g} µm)")  # fmt: skip
    if fe > fe_limit:
        out["disagree"].append(
            f"RMS following error {fe * 1e3:.1f} mrad (limit {fe_limit * 1e3:.1f})"
        )
    if valve_diff > valve_limit:
        out["disagree"].append(f"valve open {s.valve_reported_open_s:.2f} s reported, "
                               f"{s.valve_planned_open_s:.2f} s planned")  # fmt: skip
    out["lines"] = [
        f"film          max |virtual − plan| {np.abs(diff).max():.2f} µm "
        f"(limit {tol:g} µm), mean {diff.mean():+.2f} µm (limit ±{0.1 * tol:g} µm)",
        f"tracking      RMS following error {fe * 1e3:.2f} mrad (limit {fe_limit * 1e3:.1f}), "
        f"max {fe_max * 1e3:.1f} mrad",
        f"valve         reported open {s.valve_reported_open_s:.2f} s, planned "
        f"{s.valve_planned_open_s:.2f} s",
    ]
    return out


def _rms_following_error(log_path: Path, joints) -> float:
    """Worst joint's RMS of |q_cmd(k-1) - q_meas(k)| over the program's cycles (the
    executor's own measure; its maximum is dominated by the host's hiccups)."""
    log = np.genfromtxt(log_path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    run = log[log["phase"] == "run"]
    if run.size < 2:
        return 0.0
    worst = 0.0
    for name in joints:
        err = run[f"cmd_{name}"][:-1] - run[f"meas_{name}"][1:]
        worst = max(worst, float(np.sqrt(np.mean(err**2))))
    return worst


# ---------------------------------------------------------------------- serve
def stage_serve(dep: Deployment, printer=print, max_cycles: int | None = None,
                idle_timeout_s: float | None = None) -> int:  # fmt: skip
    """The line loop: wait for part present + a rising cycle start, move to the start, run
    the program, report cycle done + result code; after a fault wait for a rising operator
    reset, reset the drivers and go on. Ends on SIGINT / SIGTERM, after ``max_cycles`` or
    ``idle_timeout_s`` without a cycle start."""
    import signal

    started = _utc()
    traj = _program(dep)
    out = _stage_dir(dep, "serve")
    session = CellSession(dep, traj, out)
    plc = session.plc()
    stop: list[str] = []
    previous = {s: signal.signal(s, lambda n, f: stop.append(signal.Signals(n).name))
                for s in (signal.SIGINT, signal.SIGTERM)}  # fmt: skip
    cycles: list[dict] = []
    steps: list[StepResult] = []
    code = Exit.OK
    try:
        if plc is None or any(plc.worker is None or n not in plc.worker.desired
                              for n in ("cycle_done", "result_code")):  # fmt: skip
            raise StageFailed(Exit.NOT_READY, "serve: the PLC register map needs cycle_done and "
                              "result_code commands (docs/deploy.md)")  # fmt: skip
        w = plc.worker

        def inputs() -> dict:
            return dict(w.snapshot.values)

        def wait_for(pred, what: str) -> bool:
            t0 = time.monotonic()
            while not stop:
                if pred(inputs()):
                    return True
                if idle_timeout_s is not None and time.monotonic() - t0 > idle_timeout_s:
                    stop.append(f"no {what} for {idle_timeout_s:g} s")
                    return False
                time.sleep(0.01)
            return False

        w.set_command("cycle_done", False)
        faulted = False
        n = 0
        printer("serve: waiting for part present + cycle start")
        while not stop and (max_cycles is None or n < max_cycles):
            if faulted:
                printer("serve: FAULT: waiting for operator reset")
                if not wait_for(lambda v: not v.get("operator_reset"), "operator reset low"):
                    break
                if not wait_for(lambda v: v.get("operator_reset"), "operator reset"):
                    break
                why = session.recover()
                if why:
                    printer(f"serve: reset failed: {why}")
                    continue
                w.set_command("cycle_done", False)
                w.set_command("result_code", 0)
                faulted = False
                printer("serve: reset; waiting for part present + cycle start")
            if not wait_for(lambda v: not v.get("cycle_start"), "cycle start low"):
                break
            if not wait_for(lambda v: v.get("part_present") and v.get("cycle_start"),
                            "cycle start"):  # fmt: skip
                break
            n += 1
            w.set_command("cycle_done", False)
            cdir = out / f"cycle_{n:04d}"
            cstep: list[StepResult] = []
            session.move_then_run(traj, cdir, cstep)
            result = next((s.exit_code for s in cstep if s.exit_code != Exit.OK), Exit.OK)
            steps += cstep
            w.set_command("result_code", int(result))
            w.set_command("cycle_done", True)
            entry = {"cycle": n, "result_code": int(result), "result": result.name,
                     "dir": str(cdir), "steps": [s.to_json() for s in cstep]}  # fmt: skip
            cycles.append(entry)
            write_json_atomic(cdir / "cycle.json", entry)
            printer(
                f"serve: cycle {n}: {result.name} (result code {int(result)})"
                + ("" if result == Exit.OK else f": {cstep[-1].to_json()['stop_reason']}")
            )
            if result != Exit.OK:
                code = result
                faulted = True
        time.sleep(0.1)  # the last outputs reach the PLC before the link closes
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        entry_extra = {"cycles": cycles, "stopped_by": stop[0] if stop else "max cycles"}
        ok_cycles = sum(1 for c in cycles if c["result_code"] == 0)
        entry = {
            "started_utc": started,
            "finished_utc": _utc(),
            "ok": all(c["result_code"] == 0 for c in cycles),
            "exit_code": int(code),
            "result": code.name,
            "dir": str(out),
            "cycles_ok": ok_cycles,
            **entry_extra,
            "drivers": session.report(),
        }
        write_json_atomic(out / "serve.json", entry)
        dep.record("serve", entry)
        session.close()
    printer(f"serve: {len(cycles)} cycles, {ok_cycles} good; stopped by {entry['stopped_by']}")
    return int(code)
