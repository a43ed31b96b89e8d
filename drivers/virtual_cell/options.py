"""``virtual_cell:`` in the cell config: which transports the virtual cell replaces and how
it behaves.

The cell config describes the real cell (``hardware.arm.bus: {interface: socketcan, ...}``,
``hardware.valve.host: 10.0.0.20``). ``virtual_cell.replaces.<role>`` names the keys of
``hardware.<role>`` that the virtual cell serves instead (each key given replaces that key:
``{bus: {interface: udp_multicast, channel: 239.74.163.20}}``, ``{host: 127.0.0.1, port:
15020}``). ``spraystack virtual-cell`` serves on those, ``spraystack deploy --virtual`` talks
to them; everything else in the file is the same for both.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from stack.errors import ConfigError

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
    virtual_hardware(cfg, opts)  # the replaced entries must still be valid driver options
    joints = set(arm.get("joints", {}))
    for i, f in enumerate(opts.faults):
        if f.joint is not None and f.joint not in joints:
            raise ConfigError(f"virtual_cell.faults.{i}.joint: {f.joint!r} has no drive")
    return opts


def virtual_hardware(cfg, opts: VirtualCellOptions | None = None) -> dict:
    """The devices of the cell with the virtual cell's transports in place: ``{role:
    DeviceConfig}``. The I/O shares the valve's replacement when both are one PLC."""
    from stack.config import HardwareConfig

    opts = opts or virtual_cell_options(cfg)
    hw = cfg.hardware
    raw = {role: dict(getattr(hw, role)) for role in ("arm", "valve", "io")}
    replaces = dict(opts.replaces)
    if "io" not in replaces and raw["io"] == raw["valve"] and "valve" in replaces:
        replaces["io"] = replaces["valve"]
    merged = {role: {**entry, **replaces.get(role, {})} for role, entry in raw.items()}
    try:
        return HardwareConfig.model_validate(merged).devices()
    except ConfigError as exc:
        raise ConfigError(f"virtual_cell.replaces: {exc}") from None
