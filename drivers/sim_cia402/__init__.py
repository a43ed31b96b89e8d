"""A simulated CiA 402 servo drive (cyclic synchronous position) from its EDS, one per joint
of an arm, on the arm's CAN bus: the simulated device standing in for the ``canopen-402``
driver's drives (entry point ``spraystack.simulated_devices``).

It attaches to the bus exactly as a real drive: NMT boot-up, heartbeat producer, SDO server
on its object dictionary, PDO mapping by the DS301 rules, SYNC-driven CSP, the CiA 402 state
machine with the standard's transition numbers, EMCY; it stages its own faults in the shared
vocabulary (:mod:`stack.hal.faults`) and records what it was sent (``received()``). It knows
the wire and the standards, never the master: nothing here imports ``drivers.canopen402``.

Startable alone on a bus: ``python -m drivers.sim_cia402 --serve 127.0.0.1:0 --nodes 1,2,3``
(see ``--help``). Modules: :mod:`.cia301`, :mod:`.cia402` (the standards' tables),
:mod:`.sdo`, :mod:`.drive` (one drive), :mod:`.axes` (what it moves), :mod:`.device` (the
drives of one bus), :mod:`.options` (their settings).
"""

from __future__ import annotations

from typing import Any, ClassVar

from stack.errors import ConfigError
from stack.hal.faults import FaultKind

from .options import FAULTS, SimCia402Options


def _scales(device) -> list:
    """The joints of a ``canopen-402`` options entry (its ``joints:`` table), robot order."""
    from .axes import JointScale

    return [
        JointScale(name, j.node_id, j.counts_per_rev, j.gear_ratio, j.sign, j.zero_counts)
        for name, j in device.joints.items()
    ]


class Simulator:
    """The ``canopen-402`` simulated device: the drives of ``hardware.arm.joints`` on
    ``hardware.arm.bus``."""

    Options: ClassVar[type[SimCia402Options]] = SimCia402Options
    faults: ClassVar[frozenset[FaultKind]] = FAULTS

    @classmethod
    def check(cls, device: Any, settings: SimCia402Options) -> None:
        unknown = sorted({n for n in settings.joints_named() if n not in device.joints})
        if unknown:
            raise ValueError(f"names joints without a drive: {', '.join(unknown)}")
        writes = [f for f in settings.faults if f.kind is FaultKind.BUS_WRITE_ERROR]
        if writes and device.bus.interface != "virtual":
            raise ValueError(
                "bus_write_error: the simulated drives refuse the master's frames on an "
                "in-process virtual bus only"
            )

    # ------------------------------------------------------------------ served (virtual cell)
    @classmethod
    def check_served(cls, device: Any) -> None:
        """The bus must reach other processes of this machine and nothing else: the loopback
        bus served here (``remote``, ws://127.0.0.1:PORT/), a Linux ``vcan``, or
        udp_multicast with allow_off_host (a simulation over a private test network)."""
        from drivers.canbus import LOOPBACK_BUS_HINT
        from drivers.canbus.loopback import serve_address

        bus = device.bus
        if bus.interface == "remote":
            try:
                serve_address(str(bus.channel))
            except ValueError as exc:
                raise ValueError(f"bus.channel: {exc}") from None
        elif not (
            bus.interface == "udp_multicast"  # allowed by BusOptions only with allow_off_host
            or (bus.interface == "socketcan" and str(bus.channel).startswith("vcan"))
        ):
            raise ValueError(
                f"bus: {bus.interface}:{bus.channel} is not a bus the virtual cell serves to "
                f"another process on this machine; name its loopback bus {LOOPBACK_BUS_HINT}"
            )

    @classmethod
    def ephemeral(cls, device: Any) -> bool:
        from drivers.canbus.loopback import serve_address

        bus = device.bus
        return bus.interface == "remote" and serve_address(str(bus.channel))[1] == 0

    @classmethod
    def served_entry(cls, device: Any, endpoints: dict) -> dict:
        return {
            "bus": {**device.bus.model_dump(mode="json"), "channel": endpoints["can"]["channel"]}
        }

    @classmethod
    def create(cls, device: Any, settings: SimCia402Options, context: Any):
        from .device import SimulatedDrives

        try:
            cls.check(device, settings)
        except ValueError as exc:
            raise ConfigError(f"simulated drives: {exc}") from None
        scales = _scales(device)
        order = list(context.robot.joint_names)
        scales.sort(key=lambda s: order.index(s.name) if s.name in order else len(order))
        plant = None
        if settings.motion == "plant":
            plant = context.plant
            if plant is None:
                raise ConfigError(
                    "simulated drives: motion 'plant' needs the cell's simulated arm (a "
                    "drake-sim driver serving the valve or the I/O); or motion: follower"
                )
        initial_q = None
        if context.initial_q is not None:
            q = list(context.initial_q)
            initial_q = [q[order.index(s.name)] if s.name in order else 0.0 for s in scales]
        return SimulatedDrives(
            device.bus.can_kwargs(),
            scales,
            settings,
            clock=context.clock,
            plant=plant,
            initial_q=initial_q,
            realtime=context.realtime,
        )


__all__ = ["Simulator", "SimCia402Options"]
