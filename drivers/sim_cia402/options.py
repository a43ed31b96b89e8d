"""The simulated drives' own settings (``simulated.arm:`` of a cell, ``virtual_cell.devices.arm:``,
``python -m drivers.sim_cia402 --settings``): how they move, what they stage, and how a
fixture makes one of them misbehave before anything moves."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from stack.hal.faults import FaultKind, FaultSpec, check_faults
from stack.options import ConfigPath, Options

#: the kinds a simulated drive stages (stack.hal.faults); bus_write_error on an in-process
#: virtual bus only (the drives refuse the master's frames there)
FAULTS = frozenset(
    {
        FaultKind.DRIVE_FAULT,
        FaultKind.HEARTBEAT_LOSS,
        FaultKind.DRIVE_SILENT,
        FaultKind.TPDO_DROP,
        FaultKind.TPDO_LATE,
        FaultKind.DRIVE_REBOOT,
        FaultKind.BUS_WRITE_ERROR,
    }
)


class RefuseSpec(Options):
    """An SDO write the drive of ``joint`` answers with abort ``abort``."""

    joint: str
    index: int = Field(ge=0, le=0xFFFF)
    subindex: int = Field(0, ge=0, le=0xFF)
    abort: int = Field(0x06090030, ge=0, le=0xFFFFFFFF)


class SimCia402Options(Options):
    """``motion``: ``plant`` = the drives move the cell's simulated arm (the drake-sim
    driver's plant, which must then serve the valve or the I/O); ``follower`` = each drive its
    own velocity- and acceleration-limited follower with a first-order lag ``lag_s``.

    ``faults`` strike at ``at_s`` of drive time (the run's time in a lock-step run).
    ``missing`` / ``identity`` / ``refuse`` / ``fixed_mapping``: a drive absent from the bus,
    one reporting another vendor id and product code, one refusing a write, one that
    acknowledges PDO mapping writes without applying them (a fixed layout that does not say
    so)."""

    motion: Literal["plant", "follower"] = "plant"
    lag_s: float = Field(0.0, ge=0, le=1.0)
    faults: list[FaultSpec] = []
    missing: list[str] = []
    identity: dict[str, tuple[int, int]] = {}
    refuse: list[RefuseSpec] = []
    fixed_mapping: list[str] = []
    eds: ConfigPath | None = None  # the drives' EDS (default: paint_drive.eds beside this)

    @field_validator("faults")
    @classmethod
    def _stageable(cls, faults: list[FaultSpec]) -> list[FaultSpec]:
        check_faults(faults, FAULTS, "the simulated CiA 402 drive")
        return faults

    def joints_named(self) -> list[str]:
        """Every joint these settings name (checked against the drives' table)."""
        named = [str(f.joint) for f in self.faults if isinstance(f.joint, str)]
        named += self.missing + list(self.identity) + [r.joint for r in self.refuse]
        return named + self.fixed_mapping
