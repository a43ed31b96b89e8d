"""What ``spraystack deploy check`` asks of the CAN arm (``CommissioningChecks``,
stack/hal/protocols.py): the CAN interface before connecting, then each drive configured and
left disabled — identity (0x1018), name (0x1008), firmware (0x100A), software position
limits (0x607D) and maximum velocity (0x607F) against the robot description, the PDO mapping
— and the drives' identities for the deployment manifest. Objects are read through the
master's typed SDO read (the object dictionary decodes them)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from urllib.parse import urlsplit

from stack.hal.checks import CheckContext, CheckItem

from . import objects as o
from .master import Refused
from .options import BusOptions, CanOpen402Options

LABEL = "drives"
DEVICE_NAME, SOFTWARE_VERSION = 0x1008, 0x100A  # CiA 301 optional objects: name, firmware


# ---------------------------------------------------------------------- before connecting
def transport_checks(options: CanOpen402Options, context: CheckContext) -> list[CheckItem]:
    """The CAN interface the driver will open: SocketCAN's link up at the configured
    bitrate, the virtual cell's loopback bus answering, any other interface opened once;
    python-can's in-process ``virtual`` and (on a real cell) ``udp_multicast`` are ✗."""
    bus = options.bus
    iface, channel = bus.interface, str(bus.channel)
    name = f"CAN {iface}:{channel}"
    if iface == "socketcan":
        return _socketcan_items(name, channel, bus.bitrate)
    if iface == "virtual":
        return [CheckItem("machine", name, False,
                          "python-can's virtual bus reaches this process only",
                          "name the real interface (socketcan ...) or the virtual cell's "
                          "loopback bus (interface: remote) in the config")]  # fmt: skip
    if iface == "udp_multicast" and not context.virtual:  # allow_off_host: never a cell's
        why = ("udp_multicast is a simulation bus that leaves this machine (allow_off_host), "
               "not a real cell's CAN interface")  # fmt: skip
        fix = "name the cell's CAN interface (socketcan can0 ...)"
        return [CheckItem("machine", name, False, why, fix)]
    if iface == "udp_multicast":
        try:
            import msgpack  # noqa: F401
        except ImportError:
            return [CheckItem("machine", name, False, "python-can udp_multicast needs msgpack",
                              "pip install 'spray-stack[off-host]'")]  # fmt: skip
    if iface == "remote" and context.virtual and not urlsplit(channel).port:
        why = "no virtual cell answered on its control port with the port it serves CAN on"
        return [CheckItem("machine", name, False, why, context.start_virtual_cell())]
    return [_open_once(name, bus, context)]


def _socketcan_items(name: str, channel: str, bitrate: int) -> list[CheckItem]:
    sys_dir = Path("/sys/class/net") / channel
    if not sys_dir.exists():
        return [CheckItem("machine", name, False, f"no interface {channel} in /sys/class/net",
                          "load the adapter's driver (modprobe gs_usb / peak_usb / ...) and "
                          "check `ip link`")]  # fmt: skip
    operstate, flags = sys_dir / "operstate", sys_dir / "flags"
    state = operstate.read_text().strip() if operstate.exists() else "?"
    up = bool(int(flags.read_text(), 16) & 0x1) if flags.exists() else False  # IFF_UP
    bring_up = f"sudo ip link set {channel} up type can bitrate {bitrate}"
    info = _ip_link(channel) or {}
    rate = info.get("linkinfo", {}).get("info_data", {}).get("bittiming", {}).get("bitrate")
    return [
        CheckItem("machine", f"{name} up", up, f"operstate {state}", bring_up),
        CheckItem("machine", f"{name} bitrate", rate == bitrate,
                  f"{rate} bit/s (config {bitrate})" if rate else "bit timing not readable",
                  f"sudo ip link set {channel} down; {bring_up}"),
    ]  # fmt: skip


def _ip_link(name: str) -> dict | None:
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


def _open_once(name: str, bus: BusOptions, context: CheckContext) -> CheckItem:
    import can

    from drivers.canbus.loopback import shutdown_bus

    kwargs = bus.can_kwargs()
    if bus.interface == "udp_multicast":
        kwargs.pop("bitrate", None)
    try:
        shutdown_bus(can.Bus(**kwargs))
    except Exception as exc:  # python-can backends raise their own kinds
        return CheckItem("machine", name, False, f"cannot open: {str(exc).splitlines()[0]}",
                         _unreachable_fix(bus, context))  # fmt: skip
    return CheckItem("machine", name, True, "opens")


def _unreachable_fix(bus: BusOptions, context: CheckContext) -> str:
    """What to do when the bus cannot be opened, for the kind of transport it is."""
    if context.virtual:
        return context.start_virtual_cell()
    if bus.interface == "remote":
        return (f"start the process that serves {bus.channel} (a virtual cell: "
                f"`{context.virtual_cell_command}`; an adapter on another machine: "
                "python-can-remote's server there)")  # fmt: skip
    return "check the adapter, its driver and permissions (group dialout / plugdev)"


def _silent_fix(bus: BusOptions, context: CheckContext) -> str:
    """What to do when the drives do not answer (or the bus does not open at configure)."""
    if context.virtual:
        return (f"{context.start_virtual_cell()}; if it runs, its log (virtual_cell.log in "
                "its --out directory) says why its drives did not answer")  # fmt: skip
    if bus.interface == "remote":
        return (f"{_unreachable_fix(bus, context)}; its drives must use the node ids of "
                "hardware.arm.joints")  # fmt: skip
    return ("check drive power, node ids (hardware.arm.joints), bitrate, wiring and 120 Ω "
            "termination; `candump` must show each node's heartbeat")  # fmt: skip


# ---------------------------------------------------------------------- the drives
def checks(be, context: CheckContext) -> list[CheckItem]:
    """Configure the drives (NMT, SDO, PDO mapping read back; nothing enabled), then each
    drive's identity, firmware and limits; ``be``: the unconfigured CanOpen402Backend."""
    bus = be.options.bus
    be.commissioning_facts = {}
    if bus.interface == "udp_multicast" and not context.virtual:
        return [CheckItem("devices", f"{LABEL} answer", False,
                          "not asked: udp_multicast is not a cell's bus (machine ✗)",
                          "name the cell's CAN interface in hardware.arm.bus")]  # fmt: skip
    r = be.configure()
    if not r:
        return [CheckItem("devices", f"{LABEL} answer", False, r.error, _silent_fix(bus, context))]
    items: list[CheckItem] = []
    drives = []
    m = be.master
    fix = _silent_fix(bus, context)
    for j in m.joints:
        try:
            ident = _identity(m, j.name)
            lo = m.read_object(j.name, o.SOFTWARE_POSITION_LIMIT, 1)
            hi = m.read_object(j.name, o.SOFTWARE_POSITION_LIMIT, 2)
            vmax = m.read_object(j.name, o.MAX_PROFILE_VELOCITY)
        except Refused as exc:  # an SDO that times out or is aborted
            items.append(CheckItem("devices", f"{j.label} identity", False, str(exc), fix))
            continue
        drives.append({"joint": j.name, "node_id": j.node_id, **ident})
        items.append(CheckItem(
            "devices", f"{j.label} identity", True,
            f"vendor 0x{ident['vendor_id']:08X} product 0x{ident['product_code']:08X} "
            f"rev 0x{ident['revision']:08X} serial {ident['serial']}, "
            f"firmware {ident['firmware']}",
        ))  # fmt: skip
        items.append(_limits_item(j, lo, hi, vmax, be.options.velocity_margin))
    if drives:
        ff = be.options.velocity_feedforward
        items.append(CheckItem(
            "devices", "PDO mapping", True,
            f"{len(drives)} drives: RPDO1 {_hex(o.CONTROLWORD)}+{_hex(o.TARGET_POSITION)}"
            f"{', RPDO2 ' + _hex(o.VELOCITY_OFFSET) if ff else ''}, "
            f"TPDO1 {_hex(o.STATUSWORD)}+{_hex(o.POSITION_ACTUAL)}"
            f"{', TPDO2 ' + _hex(o.VELOCITY_ACTUAL) if ff else ''} "
            "written and read back, transmission type 1 (every SYNC)",
        ))  # fmt: skip
    be.commissioning_facts = {"drives": drives, "can_bus_load_worst_case": m.bus_load}
    return items


def _identity(m, joint: str) -> dict:
    """0x1018 (vendor, product, revision, serial), and the optional name and firmware."""
    subs = ("vendor_id", "product_code", "revision", "serial")
    ident = {key: int(m.read_object(joint, o.IDENTITY, k)) for k, key in enumerate(subs, 1)}
    for index, key in ((DEVICE_NAME, "device_name"), (SOFTWARE_VERSION, "firmware")):
        try:
            ident[key] = str(m.read_object(joint, index)).rstrip("\x00")
        except Refused as exc:  # optional objects: a drive may not have them
            ident[key] = f"not readable ({str(exc).split(': ', 1)[-1]})"
    return ident


def _limits_item(j, lo: int, hi: int, vmax: int, margin: float) -> CheckItem:
    """The drive's software position limits and maximum velocity against the robot's."""
    want_lo, want_hi = sorted((j.to_counts(j.lower), j.to_counts(j.upper)))
    want_v = int(round(margin * j.velocity * j.counts_per_rad))
    ok = abs(lo - want_lo) <= 1 and abs(hi - want_hi) <= 1 and abs(vmax - want_v) <= 1
    return CheckItem(
        "devices", f"{j.label} limits", ok,
        f"{_hex(o.SOFTWARE_POSITION_LIMIT)} [{j.to_rad(lo if j.sign > 0 else hi):+.3f}, "
        f"{j.to_rad(hi if j.sign > 0 else lo):+.3f}] rad, {_hex(o.MAX_PROFILE_VELOCITY)} "
        f"{vmax / j.counts_per_rad:.3f} rad/s (robot: [{j.lower:+.3f}, {j.upper:+.3f}], "
        f"{j.velocity:.3f} × {margin})",
        "the drive keeps other limits than the robot description: check its parameter set / "
        "write protection",
    )  # fmt: skip


def _hex(index: int) -> str:
    return f"0x{index:04X}"


def manifest_entries(be) -> dict:
    """The drives' identities and firmware and the bus load, as the last check read them."""
    return dict(getattr(be, "commissioning_facts", {}))
