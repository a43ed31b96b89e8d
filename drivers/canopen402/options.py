"""``hardware.arm: {driver: canopen-402, ...}``: the typed options of the CAN arm."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from stack.options import ConfigPath

from . import faults as f

_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

#: the loopback bus a config names instead of udp_multicast (served by :mod:`.loopback`)
LOOPBACK_BUS_HINT = "{interface: remote, channel: 'ws://127.0.0.1:PORT/'}"


class BusOptions(BaseModel):
    """The CAN interface as python-can opens it: ``interface`` (socketcan, pcan, kvaser,
    ixxat, vector, slcan, remote, virtual, ...), ``channel``, ``bitrate``; any other key goes
    to ``can.Bus`` as is (:meth:`can_kwargs`).

    ``udp_multicast`` is refused unless ``allow_off_host``: it sends every frame to a
    multicast group on the machine's network, so a simulated bus would reach the plant's
    network (and another engineer's simulation on it). The virtual cell's bus is
    ``{interface: remote, channel: ws://127.0.0.1:PORT/}``, on loopback only."""

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    interface: str
    channel: str | int
    bitrate: int = Field(1_000_000, gt=0, le=1_000_000)
    # a simulation spread over machines of a private test network: udp_multicast allowed
    allow_off_host: bool = False

    @model_validator(mode="after")
    def _on_host(self) -> BusOptions:
        if self.interface == "udp_multicast" and not self.allow_off_host:
            raise ValueError(
                "udp_multicast sends every frame out of this machine to a multicast group on "
                f"its network; use the loopback bus {LOOPBACK_BUS_HINT} (allow_off_host: true "
                "only for a simulation spread over machines of a private test network)"
            )
        return self

    def can_kwargs(self) -> dict:
        """The keyword arguments of ``can.Bus``."""
        return self.model_dump(exclude={"allow_off_host"})


class JointDriveOptions(BaseModel):
    model_config = _STRICT

    node_id: int = Field(ge=1, le=127)
    counts_per_rev: int = Field(gt=0)  # encoder counts per motor revolution
    gear_ratio: float = Field(gt=0)  # motor revolutions per joint revolution
    sign: Literal[1, -1] = 1  # +1: positive counts = positive joint angle
    zero_counts: int = 0  # encoder counts at joint angle 0
    vendor_id: int | None = Field(None, ge=0, le=0xFFFFFFFF)  # expected 0x1018:01
    product_code: int | None = Field(None, ge=0, le=0xFFFFFFFF)  # expected 0x1018:02


class FaultSpec(BaseModel):
    """An injected fault: ``kind`` and when (run time ``at_s``); ``joint`` for drive faults."""

    model_config = _STRICT

    kind: Literal[
        "drive_fault",
        "heartbeat_stop",
        "node_silent",
        "tpdo_drop",
        "tpdo_late",
        "reboot",
        "bus_write_error",
    ]
    at_s: float = Field(0.0, ge=0)
    joint: str | None = None
    emcy_code: int = Field(0xFF00, ge=0, le=0xFFFF)
    count: int | None = Field(None, ge=1)
    delay_cycles: int = Field(3, ge=1)
    duration_s: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _joint(self) -> FaultSpec:
        if (self.kind == "bus_write_error") != (self.joint is None):
            need = "takes no joint" if self.kind == "bus_write_error" else "needs a joint"
            raise ValueError(f"fault {self.kind!r} {need}")
        return self

    def build(self, node_id: int | None):
        if self.kind == "bus_write_error":
            return f.BusWriteError(self.at_s, self.duration_s)
        kinds: dict[str, Any] = {
            "drive_fault": lambda: f.DriveFault(node_id, self.at_s, self.emcy_code),
            "heartbeat_stop": lambda: f.HeartbeatStop(node_id, self.at_s),
            "node_silent": lambda: f.NodeSilent(node_id, self.at_s),
            "tpdo_drop": lambda: f.TpdoDrop(node_id, self.at_s, self.count),
            "tpdo_late": lambda: f.TpdoLate(node_id, self.at_s, self.delay_cycles),
            "reboot": lambda: f.NodeReboot(node_id, self.at_s),
        }
        return kinds[self.kind]()


class RefuseSpec(BaseModel):
    """A write the simulated drive of ``joint`` answers with SDO abort ``abort``."""

    model_config = _STRICT

    joint: str
    index: int = Field(ge=0, le=0xFFFF)
    subindex: int = Field(0, ge=0, le=0xFF)
    abort: int = Field(0x06090030, ge=0, le=0xFFFFFFFF)


class SimulateOptions(BaseModel):
    """Simulated drives on the same bus (commissioning without hardware).

    ``motion``: ``plant`` = the drives move the Drake-simulated arm of the cell's
    ``drake-sim`` driver (it must serve the valve or the I/O); ``follower`` = each drive its
    own velocity/acceleration-limited follower with a first-order lag ``lag_s``."""

    model_config = _STRICT

    motion: Literal["plant", "follower"] = "plant"
    lag_s: float = Field(0.0, ge=0, le=1.0)
    faults: list[FaultSpec] = []
    missing: list[str] = []  # joints whose drive is not on the bus
    identity: dict[str, tuple[int, int]] = {}  # joint -> (vendor id, product code) reported
    refuse: list[RefuseSpec] = []
    fixed_mapping: list[str] = []  # joints whose drive ignores PDO mapping writes


class CanOpen402Options(BaseModel):
    model_config = _STRICT

    bus: BusOptions
    joints: dict[str, JointDriveOptions]
    velocity_feedforward: bool = True  # 0x60B1 in RPDO2, 0x606C in TPDO2
    heartbeat_ms: int = Field(100, ge=10, le=10_000)
    boot_timeout_s: float = Field(2.0, gt=0, le=60)
    sdo_timeout_s: float = Field(0.5, gt=0, le=10)
    following_error_window_deg: float = Field(2.0, gt=0, le=90)
    following_error_timeout_ms: int = Field(20, ge=0, le=65535)
    bus_load_max: float = Field(0.7, gt=0, le=1.0)
    tpdo_max_age_cycles: int = Field(2, ge=1, le=100)
    velocity_margin: float = Field(1.2, ge=1.0, le=3.0)
    sync_loss_timeout_ms: int = Field(100, ge=0, le=65535)
    eds: ConfigPath | None = None  # master-side dictionary (default: paint_drive.eds)
    trace: bool = True
    simulate: SimulateOptions | None = None

    @model_validator(mode="after")
    def _check(self) -> CanOpen402Options:
        seen: dict[int, str] = {}
        for name, joint in self.joints.items():
            other = seen.setdefault(joint.node_id, name)
            if other != name:
                raise ValueError(f"joints {other} and {name} both use node id {joint.node_id}")
        if self.simulate is not None:
            s = self.simulate
            named = [x.joint for x in s.faults if x.joint] + s.missing + list(s.identity)
            named += [r.joint for r in s.refuse] + s.fixed_mapping
            unknown = sorted({n for n in named if n not in self.joints})
            if unknown:
                raise ValueError(f"simulate names joints without a drive: {', '.join(unknown)}")
        return self
