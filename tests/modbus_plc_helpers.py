"""A cell for the modbus-plc tests: the arm on the ``fake`` driver, the valve and cell I/O on
the ``modbus-plc`` driver talking Modbus/TCP on loopback to the simulated PLC
(``drivers.sim_plc``), which the test hosts as stack.hal.simulated's host would: started
before the cell is configured, stepped after every cycle in lock-step."""

from __future__ import annotations

import numpy as np

from drivers.modbus_plc.backend import ModbusPlcBackend, ModbusPlcOptions
from drivers.sim_plc import SimPlcOptions, Simulator
from stack.hal.fake import FakeBackend, FakeOptions
from stack.hal.interfaces import CellBackend, DriverContext
from stack.hal.simulated import SimulationContext
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.setpoints import PaintSetpoints
from stack.motion.trajectory import TrajectoryFile, ValveDelays, ValveEvent

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
DT = 0.004
OPEN_S, CLOSE_S = 0.6, 1.4  # valve commanded open over this window of the sweep
GUN_OPEN, GUN_CLOSE = PAINT6.gun.valve_open_delay_s, PAINT6.gun.valve_close_delay_s
SETPOINTS = PaintSetpoints(flow=0.5, atomising_air=0.6, fan_air=0.4)


def sweep(
    duration_s=2.0, setpoints: PaintSetpoints | None = SETPOINTS, windows=None
) -> TrajectoryFile:
    """Joint 1 swings 0.2 rad; the valve open over ``windows`` (default one stroke)."""
    t = np.arange(int(round(duration_s / DT)) + 1) * DT
    q = np.tile(PAINT6.home, (len(t), 1))
    qd = np.zeros_like(q)
    q[:, 0] += 0.2 * 0.5 * (1 - np.cos(np.pi * t / duration_s))
    qd[:, 0] = 0.2 * 0.5 * np.pi / duration_s * np.sin(np.pi * t / duration_s)
    valve = np.zeros(len(t), bool)
    events = []
    for i, (a, b) in enumerate(windows or [(OPEN_S, CLOSE_S)]):
        valve |= (t >= a - 1e-9) & (t < b - 1e-9)
        events += [ValveEvent(a, True, i, a + GUN_OPEN), ValveEvent(b, False, i, b + GUN_CLOSE)]
    planning = {} if setpoints is None else {"paint_setpoints": setpoints.to_dict()}
    return TrajectoryFile(
        PAINT6.robot_id, PAINT6.joint_names, DT, t, q, qd, valve, valve_events=events,
        planning=planning, valve_delays=ValveDelays(GUN_OPEN, GUN_CLOSE),
    )  # fmt: skip


class HostedCell(CellBackend):
    """The cell with the test as the simulated PLC's host (as stack.hal.simulated's host):
    in lock-step the PLC is stepped right after each cycle with the cycle's time on the
    lock-step clock (one period per cycle, also while the executor holds its time)."""

    plc_device = None
    _last_t: float | None = None

    def cycle(self, t: float, period: float):
        r = super().cycle(t, period)
        if self.plc_device is not None and self.plc_device.clock == "external":
            if self._last_t is not None and t <= self._last_t + 0.5 * period:
                t = self._last_t + period
            self._last_t = t
            self.plc_device.step(t)
        return r

    def _deactivate_device(self):
        if self.plc_device is not None:  # nobody steps during the end of the program
            self.plc_device.run_free()
        return super()._deactivate_device()


def start_plc(options: ModbusPlcOptions, realtime: bool, **settings):
    """The simulated PLC the cell entry ``options`` reaches (its map, device id), started on
    an ephemeral loopback port; ``settings`` are its own (SimPlcOptions)."""
    clock = "host" if realtime else "external"
    context = SimulationContext(robot=PAINT6, control_period_s=DT, clock=clock)
    settings.setdefault("port", 0)
    plc = Simulator.create(options, SimPlcOptions(**settings), context)
    return plc, plc.start()["modbus"]["port"]


def plc_cell(realtime: bool = False, plc: dict | None = None, **options):
    """(cell configured and active, the modbus-plc driver, the simulated PLC)."""
    options.setdefault("timeout_s", 0.1 if realtime else 1.0)
    entry = ModbusPlcOptions(**options)
    device, port = start_plc(entry, realtime, **(plc or {}))
    entry = entry.model_copy(update={"port": port})
    context = DriverContext(
        robot=PAINT6, control_period_s=DT, initial_q=sweep().q[0], simulated_time=not realtime,
        simulated_roles=frozenset() if realtime else frozenset({"valve", "io"}),
    )  # fmt: skip
    driver = ModbusPlcBackend.create(entry, context)
    arm = FakeBackend.create(FakeOptions(), context)
    cell = HostedCell({"arm": arm, "valve": driver, "io": driver})
    cell.plc_device = device
    for step in (cell.configure, cell.activate):
        r = step()
        if not r:
            cell.close()
            device.close()
            raise AssertionError(r.error)
    return cell, driver, device
