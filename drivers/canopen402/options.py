"""``hardware.arm: {driver: canopen-402, ...}``: the typed options of the CAN arm."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.canbus import LOOPBACK_BUS_HINT, BusOptions
from stack.options import ConfigPath

_STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class JointDriveOptions(BaseModel):
    model_config = _STRICT

    node_id: int = Field(ge=1, le=127)
    counts_per_rev: int = Field(gt=0)  # encoder counts per motor revolution
    gear_ratio: float = Field(gt=0)  # motor revolutions per joint revolution
    sign: Literal[1, -1] = 1  # +1: positive counts = positive joint angle
    zero_counts: int = 0  # encoder counts at joint angle 0
    vendor_id: int | None = Field(None, ge=0, le=0xFFFFFFFF)  # expected 0x1018:01
    product_code: int | None = Field(None, ge=0, le=0xFFFFFFFF)  # expected 0x1018:02


class CanOpen402Options(BaseModel):
    model_config = _STRICT

    @model_validator(mode="before")
    @classmethod
    def _moved_keys(cls, data: Any) -> Any:
        if isinstance(data, dict) and "simulate" in data:
            raise ValueError(
                "simulate: no longer an option of canopen-402; the simulated drives are a "
                "device of their own: give their settings in the cell's simulated: section "
                "(simulated: {arm: {motion: plant}}), docs/can.md"
            )
        return data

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
    eds: ConfigPath | None = None  # master-side dictionary (default: cia402_drive.eds)
    trace: bool = True
    # where every program leaves the nodes, drives SWITCH ON DISABLED (issue 19): NMT
    # pre-operational (SDO still answered) or stopped (only NMT and heartbeat)
    end_nmt_state: Literal["pre-operational", "stopped"] = "pre-operational"

    @model_validator(mode="after")
    def _check(self) -> CanOpen402Options:
        seen: dict[int, str] = {}
        for name, joint in self.joints.items():
            other = seen.setdefault(joint.node_id, name)
            if other != name:
                raise ValueError(f"joints {other} and {name} both use node id {joint.node_id}")
        return self


__all__ = ["LOOPBACK_BUS_HINT", "BusOptions", "CanOpen402Options", "JointDriveOptions"]
