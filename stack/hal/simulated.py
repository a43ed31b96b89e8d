"""Simulated devices: plugins of their own that stand in for a real device on its real
transport (python-can's ``virtual`` is an interface of its own; ros2_control's
``mock_components`` a plugin apart from the drivers).

A simulated device attaches to the bus or the TCP port exactly as the real device would
(a CiA 402 drive answering on its node id, a PLC serving its register map on a port), knows
only the wire protocol and its contract (CiA 301/402, docs/plc.md) — never the stack's driver
— and stages its own faults (the shared vocabulary, :mod:`stack.hal.faults`). The production
driver cannot tell it from the real device. Simulated devices are found like drivers: by the
name of the driver whose device they stand in for, built-ins merged with the
``spraystack.simulated_devices`` entry-point group::

    [project.entry-points."spraystack.simulated_devices"]
    canopen-402 = "drivers.sim_cia402:Simulator"   # a class following :class:`Simulator`

Who hosts them: :class:`SimulationHost` — for ``spraystack run`` on a cell whose ``simulated:``
section names a role (in this process, lock-step or real time), for the virtual cell (its
own process, wall clock), and for the tests.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
from stack.hal.protocols import PlantAxes, PlantProvider, SimulatedValveState

GROUP = "spraystack.simulated_devices"

#: built-in simulators (driver name -> ``module:class``); entry points take precedence
BUILTIN_SIMULATORS: dict[str, str] = {}


@dataclass
class SimulationContext:
    """What a simulated device may know of the cell beyond the wire: the robot's joints and
    limits (as the drive's own parameters would hold them), the control period the bus runs
    at, which clock it runs on, and the mechanics it moves.

    ``clock``: ``host`` — the device runs on its own thread on the wall clock from
    ``start()``; ``external`` — lock-step: device time stands at 0 until the host's first
    ``step(t)`` and moves only by ``step``, except after ``run_free()``. ``realtime``: its
    threads under SCHED_FIFO where the OS allows (it stands in for hardware with its own
    processor)."""

    robot: Any  # stack.motion.robot.RobotDescription
    control_period_s: float = 0.004
    clock: Literal["host", "external"] = "host"  # external: stepped by the host (lock-step)
    plant: PlantAxes | None = None
    initial_q: np.ndarray | None = None
    log_dir: Path | None = None
    realtime: bool = False


@runtime_checkable
class SimulatedDevice(Protocol):
    """A device standing in for a real one, attached to its transport."""

    def start(self) -> dict:
        """Attach to the transport (boot-up on the bus, listen on the port); its endpoints
        as top-level JSON entries keyed by transport (``{"can": {...}}``, ``{"modbus":
        {...}, "plc_watchdog_s": ...}``): what ``virtual_cell.json`` lists."""

    def step(self, t: float) -> None:
        """Lock-step (``clock: external``): advance to device time ``t``, right after the
        cell's cycle. A free-running device (host clock) ignores it."""

    def run_free(self) -> None:
        """Lock-step: the host stops stepping (the drivers' blocking end of program,
        deactivate and close): from its last stepped time the device runs on the wall clock
        until the next ``step(t)``. A free-running device ignores it."""

    def inject(self, fault: FaultSpec) -> str:
        """Stage a fault now; what was done, in words (ValueError for a kind it cannot
        stage)."""

    def clear(self, kind: FaultKind, joint: str | None = None) -> str:
        """Undo a staged fault that a real device would recover from (a pressed E-stop
        released); what was done."""

    def received(self) -> list[dict]:
        """What the device was sent that a real device would act on, in order (commands,
        set-points, state requests): what a test checks at every ending of a program."""

    def status(self) -> dict:
        """What the device shows now, as top-level JSON entries of the virtual cell's
        ``status`` reply (``{"drives": {...}}``, ``{"plc": {...}}``)."""

    def close(self) -> None: ...


@runtime_checkable
class SimulatedPaintFlow(Protocol):
    """A simulated device at whose gun paint really flows (a PLC's valve): the film of a
    simulated arm follows it."""

    def paint_flowing(self) -> bool: ...


@runtime_checkable
class SimulatedLine(Protocol):
    """The production line's side of a simulated cell PLC: the inputs the line's sensors
    and buttons give the stack, and the cycle report the stack last wrote back."""

    def set_line_inputs(
        self, part_present: bool, cycle_start: bool, operator_reset: bool
    ) -> None: ...

    def line_report(self) -> tuple[bool, int]:
        """(cycle done, result code) as the stack last wrote them."""


@runtime_checkable
class ValveStateFollower(Protocol):
    """A driver whose simulated film follows a valve (drake-sim serving the arm of a cell
    whose valve is on a PLC): the host hands it the hosted simulated valve, so the film
    follows the paint that really flowed (:class:`stack.hal.protocols.SimulatedValveState`,
    asked at the end of each plant step), not the feedback a scan later."""

    def follow_valve_state(self, valve: Any) -> None: ...


@runtime_checkable
class ServedDevice(Protocol):
    """A simulator whose device the virtual cell can serve to the stack in another process
    of this machine (a loopback bus or port), checked before anything is started."""

    @classmethod
    def check_served(cls, device: Any) -> None:
        """ValueError ``key: problem`` (the key inside the device entry, ``bus.channel``)
        when ``device``'s transport cannot be served to other processes of this machine
        only."""

    @classmethod
    def ephemeral(cls, device: Any) -> bool:
        """Whether the transport takes a port of its own when started (port 0): the stack
        then asks the running virtual cell for it."""

    @classmethod
    def served_entry(cls, device: Any, endpoints: dict) -> dict:
        """The keys of ``device``'s entry as the running virtual cell serves them, from its
        endpoints (``virtual_cell.json``)."""


class Simulator(Protocol):
    """A simulated-device plugin: its settings model and its factory."""

    #: the device's own settings (``simulated.<role>:`` / ``virtual_cell.devices.<role>:``)
    Options: ClassVar[type]
    #: the fault kinds it stages
    faults: ClassVar[frozenset[FaultKind]]

    @classmethod
    def check(cls, device: Any, settings: Any) -> None:
        """ValueError (one line) for settings that do not fit the device (a joint without a
        drive); called when the scenario is read."""

    @classmethod
    def create(cls, device: Any, settings: Any, context: SimulationContext) -> SimulatedDevice:
        """The simulated device for ``device`` (the driver's options entry, the transport
        as the stack will reach it) with ``settings`` (its ``Options``); not started."""


@functools.cache
def registered_simulators() -> dict[str, str]:
    found = dict(BUILTIN_SIMULATORS)
    for ep in entry_points(group=GROUP):
        found[ep.name] = ep.value
    return found


def simulator_for(driver: str, where: str = "simulated") -> type:
    """The simulator plugin standing in for ``driver``'s device (one-line ConfigError)."""
    found = registered_simulators()
    if driver not in found:
        known = ", ".join(sorted(found)) or "none"
        raise ConfigError(f"{where}: no simulated device for driver {driver!r} (known: {known})")
    module_name, _, attr = found[driver].partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(
            f"{where}: simulated device for {driver!r} ({found[driver]}) cannot be loaded: {exc}"
        ) from None


class SimulationHost:
    """The simulated devices of a cell, in this process: one per simulated device entry
    (roles with equal entries, the valve and the I/O on one PLC, are one device), created
    from ``settings`` (``{role: its simulator's Options}``) for the driver entries
    ``devices`` and started before the cell is configured (:func:`stack.hal.builder.
    active_cell`).

    In lock-step (``context.simulated_time``) the host steps every device right after each
    cell cycle, on the lock-step clock: the cycle's time, or, while the executor holds its
    time (enable / disable cycles), one control period after the last — as the drivers' bus
    clocks count it, since every cycle is a period of simulated time. Before the end of a
    program it lets them run free (:meth:`run_free`)."""

    def __init__(self, settings: Mapping[str, Any], devices: Mapping[str, Any], context: Any,
                 realtime: bool = False, plant: PlantAxes | None = None):  # fmt: skip
        self.settings = dict(settings)
        self.entries = {role: devices[role] for role in self.settings}
        self.context = context
        self.realtime = realtime
        self.plant = plant
        self.devices: dict[str, SimulatedDevice] = {}
        self.endpoints: dict = {}
        self._unique: list[SimulatedDevice] = []
        self._last_t: float | None = None

    @property
    def lock_step(self) -> bool:
        return bool(getattr(self.context, "simulated_time", False))

    def start(self, cell: Any = None) -> dict:
        """Create and start every device (the plant from ``cell``'s :class:`PlantProvider`
        when none was given); in lock-step, step them after each of ``cell``'s cycles.
        Returns the endpoints (``start()`` entries merged)."""
        plant = self.plant
        if plant is None and cell is not None:
            provider = cell.capability(PlantProvider)
            plant = provider.plant_axes() if provider is not None else None
        sim_context = self._sim_context(plant)
        try:
            for role in self.settings:
                if role not in self.devices:
                    self._start_role(role, sim_context)
        except BaseException:
            self.close()
            raise
        if cell is not None:
            valve = self.capability(SimulatedValveState)
            follower = cell.capability(ValveStateFollower)
            if valve is not None and follower is not None:
                follower.follow_valve_state(valve)
            if self.lock_step:
                cell.cycle_listeners.append(self.after_cycle)
        return self.endpoints

    def serve(self, devices: Mapping[str, Any]) -> dict[str, Any]:
        """Before the cell is built: start now every device whose transport takes a port of
        its own when started (``ServedDevice.ephemeral``: a PLC on port 0; it moves no
        plant), and return ``devices`` with those entries as served (the port it took), for
        the drivers to reach it."""
        out = dict(devices)
        sim_context = self._sim_context(None)
        try:
            for role in self.settings:
                entry = self.entries[role]
                simulator = simulator_for(entry.driver, f"simulated.{role}")
                if role in self.devices or not isinstance(simulator, ServedDevice):
                    continue
                if not simulator.ephemeral(entry):
                    continue
                self._start_role(role, sim_context)
                served = type(entry).model_validate(
                    {
                        **entry.model_dump(mode="json"),
                        **simulator.served_entry(entry, self.endpoints),
                    }
                )
                for other, e in devices.items():
                    if e == entry:
                        out[other] = served
        except BaseException:
            self.close()
            raise
        return out

    def _sim_context(self, plant: PlantAxes | None) -> SimulationContext:
        ctx = self.context
        return SimulationContext(
            robot=ctx.robot,
            control_period_s=ctx.control_period_s,
            clock="external" if self.lock_step else "host",
            plant=plant,
            initial_q=getattr(ctx, "initial_q", None),
            log_dir=getattr(ctx, "log_dir", None),
            realtime=self.realtime,
        )

    def _start_role(self, role: str, sim_context: SimulationContext) -> None:
        """Create and start ``role``'s device, or give it the device of an equal entry."""
        entry, settings = self.entries[role], self.settings[role]
        for other, device in self.devices.items():
            if self.entries[other] == entry:
                if self.settings[other] != settings:
                    raise ConfigError(
                        f"simulated.{role}: one device with another role (equal hardware "
                        "entries): give its settings once"
                    )
                self.devices[role] = device
                return
        simulator = simulator_for(entry.driver, f"simulated.{role}")
        device = simulator.create(entry, settings, sim_context)
        self.devices[role] = device
        self._unique.append(device)
        self.endpoints.update(device.start())

    def after_cycle(self, t: float, period: float) -> None:
        """A cell cycle ended at executor time ``t``: the devices step to the lock-step
        clock."""
        last = self._last_t
        if last is not None and t <= last + 0.5 * period:
            t = last + period
        self._last_t = t
        self.step(t)

    def step(self, t: float) -> None:
        for device in self._unique:
            device.step(t)

    def run_free(self) -> None:
        for device in self._unique:
            device.run_free()

    def device(self, role: str) -> SimulatedDevice:
        return self.devices[role]

    @property
    def unique_devices(self) -> list[SimulatedDevice]:
        """Every device once (roles sharing one are one)."""
        return list(self._unique)

    def capability(self, protocol: type) -> Any | None:
        """The first device implementing ``protocol`` (e.g. :class:`SimulatedPaintFlow`)."""
        return next((d for d in self._unique if isinstance(d, protocol)), None)

    def close(self) -> None:
        for device in reversed(self._unique):
            with contextlib.suppress(Exception):
                device.close()
        self._unique = []  # self.devices stays: what they received, read after the end
