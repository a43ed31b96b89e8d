"""Commissioning checks: the rows of ``spraystack deploy check`` and what a driver is told
when it is asked for its own (:class:`stack.hal.protocols.CommissioningChecks`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class CheckItem:
    """One row of the checklist: ✓ or ✗, what was found, and under a ✗ what to do."""

    group: str  # machine, network, program, devices, cell
    name: str
    ok: bool
    detail: str = ""
    fix: str = ""

    def line(self) -> str:
        text = f"{'✓' if self.ok else '✗'} {self.group:8s} {self.name}"
        if self.detail:
            text += f": {self.detail}"
        if not self.ok and self.fix:
            text += f"\n      fix: {self.fix}"
        return text

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CheckContext:
    """What the deploy job tells a driver about the checks it asks for."""

    #: the transports are the virtual cell's (``--virtual``), not the real cell's
    virtual: bool = False
    #: what starts the process serving the virtual cell's transports (advice under a ✗)
    virtual_cell_command: str = "spraystack virtual-cell CELL.yaml"
    #: a device link's request round trip: p99 above this is a ✗ (``deploy.rtt_max_ms``)
    round_trip_max_ms: float = 20.0
    #: the cell runs under the line's start / done handshake (``deploy.serve``): the line
    #: signals must be mapped
    line_handshake: bool = False

    def start_virtual_cell(self) -> str:
        """The fix for a virtual-cell transport that does not answer."""
        return f"start `{self.virtual_cell_command}` first (it serves this cell's transports)"
