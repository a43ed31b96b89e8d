"""The PLC program of docs/plc.md and the process it drives, scan by scan.

What a PLC programmed to the contract does each scan (``scan(t)``, ``t`` on the PLC clock):

* **heartbeat watchdog**: the heartbeat register not changed for ``watchdog_s`` while the
  watchdog is armed -> trip: valve solenoid off, atomising / fan air off, ``plc_ready`` off,
  ``fault_code`` 1. Armed while ``program_active`` is set; in a map without
  ``program_active`` (the contract before it) always, once the heartbeat has changed.
  After a trip the valve opens again only after ``valve_open`` went False then True;
* ``plc_ready`` False until the heartbeat has changed once after power-up;
* **program handshake** (``program_active``, optional): outside a program the solenoid stays
  off and the air off whatever the commands; the end of a program (True -> False) disarms
  the watchdog, so a heartbeat that stops afterwards is no fault;
* E-stop chain open or booth door open: solenoid and air off whatever the command;
* the spray valve (:class:`stack.sim.devices.ValveModel`: opening / closing delays), paint
  flow following its set-point through a first-order lag while paint flows, supply pressure
  likewise; the **valve position monitor**: the needle not where the solenoid drives it
  ``delay + monitor_margin_s`` after a change -> fault code 2 and the paint supply shut off
  upstream of the gun (``valve_open`` feedback = paint really flowing).

The register image is the PLC's memory as the Modbus server serves it: ``image[table]
[address]`` = a bit or a 16-bit word.
"""

from __future__ import annotations

import logging
import math

from stack.hal.valve import ValveModel

from .registers import BIT_TABLES, PlcMap, Signal

log = logging.getLogger(__name__)

#: fault_code values of the contract
FAULT_CODES = {0: "no fault", 1: "heartbeat watchdog tripped", 2: "valve position disagrees"}

#: feedback the program writes each scan (others, e.g. the line's part_present, are wired
#: inputs: :meth:`PlcProgram.set_input`)
PROGRAM_OUTPUTS = frozenset(
    {
        "valve_open",
        "estop_chain_closed",
        "door_closed",
        "plc_ready",
        "paint_pressure",
        "flow",
        "fault_code",
    }  # fmt: skip
)


def contract_watchdog_s(control_period_s: float) -> float:
    """docs/plc.md: the watchdog time a cell leaves unset, 3 control periods and >= 20 ms."""
    return max(3 * control_period_s, 0.020)


class PlcProgram:
    def __init__(
        self,
        plc_map: PlcMap,
        valve: ValveModel,
        watchdog_s: float,
        flow_time_constant_s: float = 0.05,
        pressure_nominal_bar: float = 3.0,
        pressure_time_constant_s: float = 0.1,
        monitor_margin_s: float = 0.1,
    ):
        self.map = plc_map
        self.valve = valve
        self.watchdog_s = float(watchdog_s)
        self.flow_tau_s = flow_time_constant_s
        self.pressure_nominal_bar = pressure_nominal_bar
        self.pressure_tau_s = pressure_time_constant_s
        self.monitor_margin_s = monitor_margin_s
        tables = ("coil", "discrete_input", "holding_register", "input_register")
        self.image: dict[str, dict[int, int | bool]] = {t: {} for t in tables}
        for s in plc_map.signals.values():
            for a in s.addresses:
                self.image[s.table][a] = False if s.table in BIT_TABLES else 0
        # process and wiring
        self.estop_pressed = False
        self.door_closed = True
        self.supply_bar: float | None = None  # None: nominal
        self.supply_cut = False  # the paint shut-off upstream of the gun (fault 2 closes it)
        # state
        self.t = 0.0
        self.flow = 0.0
        self.pressure_bar = pressure_nominal_bar
        self.ready = False
        self.fault_code = 0
        self.atomising_air = 0.0  # fraction of full air actually on
        self.fan_air = 0.0
        self.in_program = False
        self._hb = self.get(plc_map.command("heartbeat"))
        self._hb_t: float | None = None
        self._tripped = False
        self._await_close = False
        self._last_valve_cmd = False
        self.watchdog_trips: list[float] = []
        self.program_starts: list[float] = []
        self.program_ends: list[float] = []
        self.valve_events: list[tuple[float, bool]] = []  # (t, paint flowing)
        self._publish()

    # ------------------------------------------------------------------ the image
    def get(self, s: Signal | None, default=None):
        if s is None:
            return default
        table = self.image[s.table]
        return s.unpack(table[s.address] if s.type == "bool" else [table[a] for a in s.addresses])

    def put(self, s: Signal | None, value) -> None:
        if s is None:
            return
        raw = s.pack(value)
        table = self.image[s.table]
        if s.type == "bool":
            table[s.address] = raw
        else:
            for a, word in zip(s.addresses, raw, strict=True):
                table[a] = word

    def command(self, name: str, default=None):
        return self.get(self.map.command(name), default)

    def set_input(self, name: str, value) -> None:
        """A wired input the program does not compute (the line's part_present, ...)."""
        s = self.map.feedback(name)
        if s is None:
            raise KeyError(f"feedback.{name} is not in the register map")
        if name in PROGRAM_OUTPUTS:
            raise KeyError(f"feedback.{name} is computed by the PLC program, not wired")
        self.put(s, value)

    # ------------------------------------------------------------------ the scan
    def scan(self, t: float) -> None:
        """One scan at PLC time ``t`` (never back in time)."""
        t = max(float(t), self.t)
        dt, self.t = t - self.t, t
        hb = self.command("heartbeat")
        if hb != self._hb:
            self._hb, self._hb_t = hb, t
        alive = self._hb_t is not None and t - self._hb_t <= self.watchdog_s + 1e-12
        handshake = self.map.command("program_active") is not None
        in_program = bool(self.command("program_active")) if handshake else True
        if in_program != self.in_program and handshake:
            (self.program_starts if in_program else self.program_ends).append(t)
        self.in_program = in_program
        armed = in_program and self._hb_t is not None
        if armed and not alive and not self._tripped:
            self._tripped = True
            self.watchdog_trips.append(t)
            log.warning("simulated PLC: heartbeat stopped, watchdog trips at %.3f s", t)
        elif self._tripped and alive:
            self._tripped, self._await_close = False, True
        if handshake and not in_program:
            self._tripped = False  # the program ended: a stopped heartbeat is no fault
        want_open = bool(self.command("valve_open"))
        if not want_open:
            self._await_close = False
        self.ready = alive and not self._tripped
        may_spray = self.ready and in_program and not self.estop_pressed and self.door_closed
        self.valve.set_power(may_spray and not self._await_close, t)
        if want_open != self._last_valve_cmd:
            self.valve.command(want_open, t)
            self._last_valve_cmd = want_open
        self.note_valve(t)
        self.atomising_air = self._air(may_spray, "atomising_air_on", "atomising_air_setpoint")
        self.fan_air = self._air(may_spray, "fan_air_on", "fan_air_setpoint")
        setpoint = self.command("flow_setpoint", 1.0) if self.paint_flowing else 0.0
        self.flow += (max(setpoint, 0.0) - self.flow) * (1 - math.exp(-dt / self.flow_tau_s))
        supply = self.pressure_nominal_bar if self.supply_bar is None else self.supply_bar
        self.pressure_bar += (supply - self.pressure_bar) * (
            1 - math.exp(-dt / self.pressure_tau_s)
        )
        self.fault_code = 1 if self._tripped else 2 if self.supply_cut else 0
        self._publish()

    def _air(self, may_spray: bool, switch: str, setpoint: str) -> float:
        """Air actually on, as a fraction of full: the switch (on where unmapped) times the
        set-point (full where unmapped), only while the PLC may spray."""
        if not may_spray or not self.command(switch, True):
            return 0.0
        return min(max(float(self.command(setpoint, 1.0)), 0.0), 1.0)

    def note_valve(self, t: float) -> None:
        """Advance the needle to ``t``, run the position monitor, log a change of flow."""
        v = self.valve
        v.update(t)
        delay = v.open_delay_s if v._target else v.close_delay_s
        if v.flowing != v._target and t - v._since_s > delay + self.monitor_margin_s + 1e-9:
            if not self.supply_cut:
                log.warning("simulated PLC: valve position disagrees, paint supply shut off")
            self.supply_cut = True
        flowing = self.paint_flowing
        if (self.valve_events[-1][1] if self.valve_events else False) != flowing:
            self.valve_events.append((t, flowing))

    @property
    def paint_flowing(self) -> bool:
        """Paint really leaves the gun: needle open and the supply not shut off."""
        return self.valve.flowing and not self.supply_cut

    def _publish(self) -> None:
        fb = self.map.feedback
        self.put(fb("valve_open"), self.paint_flowing)
        self.put(fb("estop_chain_closed"), not self.estop_pressed)
        self.put(fb("door_closed"), self.door_closed)
        self.put(fb("plc_ready"), self.ready)
        self.put(fb("paint_pressure"), max(self.pressure_bar, 0.0))
        self.put(fb("flow"), max(self.flow, 0.0))
        self.put(fb("fault_code"), self.fault_code)
