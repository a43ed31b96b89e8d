"""Faults injected into the simulated CAN cell (``simulate.faults`` of the canopen-402
options). Drive-side faults act inside a simulated drive from run time ``at_s`` on; the bus
write error acts on the master's own CAN interface. The driver can only find out through
its normal checks (EMCY, statusword, heartbeat, TPDO age, failed writes)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DriveFault:
    """The drive faults (fault reaction, then FAULT) and sends EMCY ``emcy_code``."""

    node_id: int
    at_s: float
    emcy_code: int = 0xFF00


@dataclass(frozen=True)
class HeartbeatStop:
    """The drive stops producing heartbeats (PDOs go on)."""

    node_id: int
    at_s: float


@dataclass(frozen=True)
class NodeSilent:
    """The node sends nothing any more (no heartbeat, TPDO, SDO or EMCY); it still listens."""

    node_id: int
    at_s: float


@dataclass(frozen=True)
class TpdoDrop:
    """``count`` TPDOs (None = all from then on) are not sent."""

    node_id: int
    at_s: float
    count: int | None = None


@dataclass(frozen=True)
class TpdoLate:
    """From ``at_s`` every TPDO goes out ``delay_cycles`` SYNCs late (stale data)."""

    node_id: int
    at_s: float
    delay_cycles: int = 3


@dataclass(frozen=True)
class NodeReboot:
    """The drive resets (power glitch / watchdog): boot-up message, NMT pre-operational,
    state machine back to SWITCH ON DISABLED, torque off."""

    node_id: int
    at_s: float


@dataclass(frozen=True)
class BusWriteError:
    """The master's CAN interface refuses to send (TX queue full / bus-off) for
    ``duration_s`` (None = from then on)."""

    at_s: float
    duration_s: float | None = None


DriveSideFault = DriveFault | HeartbeatStop | NodeSilent | TpdoDrop | TpdoLate | NodeReboot
