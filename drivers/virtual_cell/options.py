"""``virtual_cell:`` in the cell config: which transports the virtual cell replaces and how
it behaves.

The cell config describes the real cell (``hardware.arm.bus: {interface: socketcan, ...}``,
``hardware.valve.host: 10.0.0.20``). ``virtual_cell.replaces.<role>`` names the keys of
``hardware.<role>`` that the virtual cell serves instead (each key given replaces that key:
``{bus: {interface: remote, channel: ws://127.0.0.1:PORT/}}``, ``{host: 127.0.0.1, port:
15020}``). ``spraystack virtual-cell`` serves on those, ``spraystack deploy --virtual`` talks
to them; everything else in the file is the same for both. The CAN bus is served on loopback
only (:mod:`drivers.canopen402.loopback`); port 0 (or none) takes an ephemeral port, which
the stack asks the running virtual cell for on its control port (:func:`served_hardware`).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from drivers.canopen402.options import LOOPBACK_BUS_HINT
from stack.errors import ConfigError, SprayStackError

_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

FaultKind = Literal[
    "estop",  # E-stop chain opened (PLC input); the PLC de-energises the valve
    "door_open",  # booth door opened (PLC input); the PLC de-energises the valve
    "pressure_drop",  # paint supply pressure falls to 0
    "drive_fault",  # one drive faults and sends EMCY emcy_code
    "heartbeat_loss",  # one drive stops its heartbeat (still answers PDOs)
    "drive_silent",  # one drive stops sending anything
    "plc_link_drop",  # the PLC closes every Modbus connection (the server keeps listening)
    "plc_kill",  # the PLC's Modbus server dies (the PLC program keeps running)
]


class VirtualFault(BaseModel):
    """A fault injected into the virtual cell ``at_s`` after the drives were first enabled
    (config) or at once (control command)."""

    model_config = _STRICT

    kind: FaultKind
    at_s: float = Field(0.0, ge=0)
    joint: str | None = None  # drive faults
    emcy_code: int = Field(0xFF00, ge=0, le=0xFFFF)

    @model_validator(mode="after")
    def _joint(self) -> VirtualFault:
        needs = self.kind in ("drive_fault", "heartbeat_loss", "drive_silent")
        if needs != (self.joint is not None):
            raise ValueError(f"fault {self.kind!r} {'needs' if needs else 'takes no'} joint")
        return self


class LineOptions(BaseModel):
    """The production line around the booth, as the virtual PLC plays it: with ``auto`` a
    part arrives ``part_interval_s`` after the last one left, cycle start is raised with it
    and both drop when the stack reports cycle done."""

    model_config = _STRICT

    auto: bool = False
    part_interval_s: float = Field(0.5, ge=0, le=600)


class VirtualCellOptions(BaseModel):
    model_config = _STRICT

    replaces: dict[Literal["arm", "valve", "io"], dict[str, Any]]
    control_port: int = Field(0, ge=0, le=65535)  # localhost TCP control port (0: ephemeral)
    start_q_deg: list[float] | None = None  # where the simulated arm stands at power-on
    sim: dict[str, Any] = {}  # drake-sim options of the simulated arm (DrakeSimOptions keys)
    faults: list[VirtualFault] = []
    line: LineOptions = LineOptions()
    replay: bool = False  # record a Meshcat replay (costs host time every frame)


def virtual_cell_options(cfg) -> VirtualCellOptions:
    """The typed ``virtual_cell:`` section (one-line ConfigError naming the key)."""
    from stack.config import _format

    if cfg.hardware is None:
        raise ConfigError("virtual_cell: needs a hardware: section (the real cell it stands for)")
    try:
        opts = VirtualCellOptions.model_validate(cfg.virtual_cell)
    except ValidationError as exc:
        raise ConfigError(_format(exc, "virtual_cell").replace(": ", ".", 1)) from None
    arm = cfg.hardware.arm
    if arm.get("driver") != "canopen-402":
        raise ConfigError(
            "virtual_cell: simulates a canopen-402 arm, "
            f"hardware.arm.driver is {arm.get('driver')!r}"
        )
    for role in ("valve", "io"):
        entry = getattr(cfg.hardware, role)
        if entry.get("driver") != "modbus-plc":
            raise ConfigError(
                f"virtual_cell: simulates a modbus-plc {role}, "
                f"hardware.{role}.driver is {entry.get('driver')!r}"
            )
    for role, keys in opts.replaces.items():
        if "driver" in keys:
            raise ConfigError(f"virtual_cell.replaces.{role}.driver: the driver stays the same")
    bus = virtual_hardware(cfg, opts)["arm"].options.bus
    if bus.interface == "remote":
        from drivers.canopen402.loopback import serve_address

        try:
            _, port = serve_address(str(bus.channel))
        except ValueError as exc:
            raise ConfigError(f"virtual_cell.replaces.arm.bus.channel: {exc}") from None
        if port == 0 and opts.control_port == 0:
            raise ConfigError(
                "virtual_cell.control_port: 0 (ephemeral) with an ephemeral CAN port: name a "
                "control port, where the stack asks the virtual cell for its CAN port"
            )
    elif not (  # udp_multicast: with allow_off_host only (BusOptions); a Linux vcan
        bus.interface == "udp_multicast"
        or (bus.interface == "socketcan" and str(bus.channel).startswith("vcan"))
    ):
        raise ConfigError(
            f"virtual_cell.replaces.arm.bus: {bus.interface}:{bus.channel} is not a bus the "
            f"virtual cell serves to another process on this machine; name its loopback bus "
            f"{LOOPBACK_BUS_HINT}"
        )
    joints = set(arm.get("joints", {}))
    for i, f in enumerate(opts.faults):
        if f.joint is not None and f.joint not in joints:
            raise ConfigError(f"virtual_cell.faults.{i}.joint: {f.joint!r} has no drive")
    return opts


def virtual_hardware(
    cfg, opts: VirtualCellOptions | None = None, can_channel: str | None = None
) -> dict:
    """The devices of the cell with the virtual cell's transports in place: ``{role:
    DeviceConfig}``. The I/O shares the valve's replacement when both are one PLC.
    ``can_channel``: the CAN bus the running virtual cell serves (its ephemeral port)."""
    from stack.config import HardwareConfig

    opts = opts or virtual_cell_options(cfg)
    hw = cfg.hardware
    raw = {role: dict(getattr(hw, role)) for role in ("arm", "valve", "io")}
    replaces = dict(opts.replaces)
    if "io" not in replaces and raw["io"] == raw["valve"] and "valve" in replaces:
        replaces["io"] = replaces["valve"]
    if can_channel is not None:
        arm = dict(replaces.get("arm", {}))
        arm["bus"] = {**arm.get("bus", raw["arm"].get("bus", {})), "channel": can_channel}
        replaces["arm"] = arm
    merged = {role: {**entry, **replaces.get(role, {})} for role, entry in raw.items()}
    try:
        return HardwareConfig.model_validate(merged).devices()
    except ConfigError as exc:
        raise ConfigError(f"virtual_cell.replaces: {exc}") from None


def served_hardware(cfg) -> dict:
    """:func:`virtual_hardware` as the stack reaches the running virtual cell: a CAN bus
    named with port 0 (ephemeral) gets the port the virtual cell reports on its control
    port; when none answers there the port stays 0 and opening the bus fails."""
    from drivers.canopen402.loopback import serve_address

    opts = virtual_cell_options(cfg)
    devices = virtual_hardware(cfg, opts)
    bus = devices["arm"].options.bus
    if bus.interface != "remote" or serve_address(str(bus.channel))[1] != 0:
        return devices
    from .control import request

    try:
        channel = request(opts.control_port, "endpoints", timeout_s=2.0)["can"]["channel"]
    except (OSError, ValueError, KeyError, SprayStackError):
        return devices
    return virtual_hardware(cfg, opts, can_channel=channel)
