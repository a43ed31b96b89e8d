"""``fake``: a pure-Python cell (no Drake, no bus) — the template a driver author copies.

It shows every duty of a driver: typed ``Options``, ``create(options, context)``, the
lifecycle hooks, non-blocking ``read`` / ``write`` / ``cycle``, enable and disable as
*requests* that the device confirms some cycles later, a fail-safe in ``_on_error``, and
device trouble reported as ``fault`` texts, never raised. It also makes the executor's tests
fast. Physics: the arm reaches each set-point at the next cycle (an ideal CSP drive), the
valve reports open / closed after its delays, time is owned by the backend (cycles × period).

Faults (the shared vocabulary, :mod:`stack.hal.faults`) are scheduled from the options
(``faults: [{kind: estop, at_s: 1.2}]``) or staged at run time with :meth:`FakeBackend.inject`.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, Field, field_validator

from stack.hal.faults import FaultKind, FaultSpec, check_faults
from stack.hal.interfaces import (
    OK,
    ArmInterface,
    ArmState,
    Backend,
    CellInputs,
    CellIOInterface,
    DriverContext,
    JointLimits,
    Lifecycle,
    Result,
    ValveInterface,
    ValveState,
)
from stack.hal.valve import ValveModel
from stack.motion.plant import urdf_position_limits
from stack.motion.trajectory import ValveDelays
from stack.options import Options

#: what the fake cell can stage (stack.hal.faults)
FAKE_FAULTS = frozenset(
    {
        FaultKind.ESTOP,
        FaultKind.DOOR_OPEN,
        FaultKind.PRESSURE_DROP,
        FaultKind.DRIVE_FAULT,
        FaultKind.VALVE_STUCK_CLOSED,
        FaultKind.CYCLE_ERROR,
    }
)


class FakeOptions(Options):
    """``hardware.<role>: {driver: fake, ...}``."""

    enable_cycles: int = Field(3, ge=0, le=1000)  # cycles a drive needs to confirm enable
    disable_cycles: int = Field(2, ge=0, le=1000)
    valve_open_delay_s: float | None = Field(None, ge=0)  # None: the robot's gun spec
    valve_close_delay_s: float | None = Field(None, ge=0)
    start: Literal["trajectory", "home"] = "trajectory"
    faults: list[FaultSpec] = []

    @field_validator("faults")
    @classmethod
    def _stageable(cls, faults: list[FaultSpec]) -> list[FaultSpec]:
        check_faults(faults, FAKE_FAULTS, "the fake driver")
        return faults


class FakeArm(ArmInterface):
    def __init__(self, be: FakeBackend, limits: JointLimits, names: tuple[str, ...], q0):
        self._be, self._limits, self._names = be, limits, names
        self.q = np.array(q0, float)
        self.qd = np.zeros(len(names))
        self._target: tuple[np.ndarray, np.ndarray] | None = None
        self.enabled = False
        self.fault: str | None = None
        self._request: tuple[bool, int] | None = None  # (enable?, cycles left)

    @property
    def label(self) -> str:
        return "fake arm"

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def limits(self) -> JointLimits:
        return self._limits

    def read(self, t: float | None = None, period: float | None = None) -> ArmState:
        return ArmState(self.q.copy(), self.qd.copy(), self.enabled, self.fault)

    def write(self, t, period, positions, velocities=None) -> Result:
        if self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"fake arm: not active ({self.state})")
        if not self.enabled:
            return Result.fail("fake arm: drives disabled, set-point refused")
        q = np.asarray(positions, float)
        if q.shape != self.q.shape or not np.all(np.isfinite(q)):
            return Result.fail(f"fake arm: set-point needs {len(self.q)} finite positions")
        v = np.zeros_like(q) if velocities is None else np.asarray(velocities, float)
        self._target = (q.copy(), v.copy())
        return OK

    def enable(self) -> Result:
        if self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"fake arm: cannot enable while {self.state}")
        if self.fault:
            return Result.fail(f"fake arm: drive fault ({self.fault}); reset first")
        if not self._be.power:
            return Result.fail("fake arm: drives have no power (E-stop chain open)")
        self._request = (True, self._be.opt.enable_cycles)
        self._settle()
        return OK

    def disable(self) -> Result:
        self._target = None
        self._request = (False, self._be.opt.disable_cycles)
        self._settle()
        return OK

    def _settle(self) -> None:
        if self._request is not None and self._request[1] <= 0:
            self.enabled, self._request = self._request[0], None

    def step(self) -> None:
        """One SYNC: apply the set-point written this cycle, advance a pending request."""
        if self.enabled and self._target is not None:
            q, v = self._target
            self.q, self.qd = q.copy(), v.copy()
        else:
            self.qd = np.zeros_like(self.q)
        self._target = None
        if self._request is not None:
            self._request = (self._request[0], self._request[1] - 1)
            self._settle()

    def drop_out(self, reason: str) -> None:
        """The drive's own fault reaction: stop and brake."""
        self.fault = self.fault or reason
        self.enabled = False
        self._request = None
        self._target = None

    def _on_deactivate(self) -> None:
        self.disable()

    def _on_error(self, reason: str) -> None:
        self.drop_out(reason)

    def _on_reset(self) -> None:
        self.fault = None


class FakeValve(ValveInterface):
    """The spray valve: the simulators' one valve model (stack.sim.devices.ValveModel) on
    the fake cell's clock."""

    def __init__(self, be: FakeBackend, delays: ValveDelays):
        self._be = be
        self.model = ValveModel(delays.open_s, delays.close_s, monitor_margin_s=None)
        self.flow: float | None = None
        self.air: float | None = None

    @property
    def label(self) -> str:
        return "fake valve"

    @property
    def commanded(self) -> bool:
        return self.model.commanded

    @property
    def flowing(self) -> bool:
        return self.model.flowing

    def read(self, t: float | None = None, period: float | None = None) -> ValveState:
        return ValveState(self.model.commanded, self.model.flowing, self.flow, self.air)

    def write(self, t: float, period: float, open_: bool) -> Result:
        if open_ and (self.state is not Lifecycle.ACTIVE or not self._be.power):
            return Result.fail(f"fake valve: cannot open while {self.state}")
        if bool(open_) != self.model.commanded:
            self.model.command(bool(open_), self._be.time)
            if not open_ and self.state is not Lifecycle.ACTIVE:
                self.shut()  # outside the loop nobody cycles: closed now
        return OK

    def set_flow(self, flow=None, atomising_air=None, fan_air=None) -> Result:
        for name, value in (("flow", flow), ("atomising air", atomising_air), ("fan air", fan_air)):
            if value is not None and not 0.0 <= value <= 1.0:
                return Result.fail(f"fake valve: {name} set-point {value} outside [0, 1]")
        self.flow, self.air = flow, atomising_air
        return OK

    def step(self, now: float) -> None:
        self.model.update(now)

    def shut(self) -> None:
        """Closed at once (power cut, fail-safe)."""
        self.model.shut(self._be.time)

    def _on_deactivate(self) -> None:
        self.shut()

    def _on_error(self, reason: str) -> None:
        self.shut()


class FakeCellIO(CellIOInterface):
    def __init__(self):
        self.estop_pressed = False
        self.door_closed = True
        self.paint_pressure_ok = True

    @property
    def label(self) -> str:
        return "fake cell I/O"

    def read(self, t: float | None = None, period: float | None = None) -> CellInputs:
        return CellInputs(self.estop_pressed, self.door_closed, self.paint_pressure_ok)


class FakeBackend(Backend):
    """A whole cell in plain Python; every role, or any subset of a composed cell."""

    driver_name: ClassVar[str] = "fake"
    provides: ClassVar[frozenset[str]] = frozenset({"arm", "valve", "io"})
    Options: ClassVar[type[BaseModel]] = FakeOptions

    def __init__(self, robot, options: FakeOptions | None = None, initial_q=None, cell_id=None):
        super().__init__(name="fake", robot_id=robot.robot_id.to_dict(), cell_id=cell_id)
        self.opt = options or FakeOptions()
        names = tuple(robot.joint_names)
        lower, upper = urdf_position_limits(robot)
        limits = JointLimits(lower, upper, robot.velocity_limits, robot.acceleration_limits)
        q0 = robot.home if initial_q is None else np.asarray(initial_q, float)
        self.arm = FakeArm(self, limits, names, q0)
        delays = ValveDelays.resolve(
            robot.gun, self.opt.valve_open_delay_s, self.opt.valve_close_delay_s
        )
        self.valve = FakeValve(self, delays)
        self.io = FakeCellIO()
        self.time = 0.0
        self.power = True
        self.cycles = 0
        self._faults = sorted(self.opt.faults, key=lambda f: f.at_s)
        self._cycle_error: str | None = None

    @classmethod
    def create(cls, options: FakeOptions, context: DriverContext) -> FakeBackend:
        q0 = None if options.start == "home" else context.initial_q
        return cls(context.robot, options, q0, context.cell_id)

    def inject(self, kind: str, text: str = "injected fault") -> None:
        """Stage a fault now (a :class:`~stack.hal.faults.FaultKind` this driver stages)."""
        fault = FaultSpec(kind=kind, at_s=self.time, text=text)
        check_faults([fault], FAKE_FAULTS, "the fake driver")
        self._apply(fault)

    def _apply(self, fault: FaultSpec) -> None:
        if fault.kind == FaultKind.ESTOP:
            self.io.estop_pressed = True
            self.power = False
            self.valve.shut()
            self.arm.drop_out("E-stop: drive power off")
        elif fault.kind == FaultKind.DOOR_OPEN:
            self.io.door_closed = False
        elif fault.kind == FaultKind.PRESSURE_DROP:
            self.io.paint_pressure_ok = False
        elif fault.kind == FaultKind.DRIVE_FAULT:
            self.arm.drop_out(fault.text)
        elif fault.kind == FaultKind.VALVE_STUCK_CLOSED:
            self.valve.model.stuck_closed = True
        elif fault.kind == FaultKind.CYCLE_ERROR:
            self._cycle_error = fault.text

    def cycle(self, t: float, period: float) -> Result:
        if self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"fake: cannot cycle while {self.state}")
        if self._cycle_error:  # a driver that cannot cycle any more fails safe, as drake-sim
            error = f"fake: {self._cycle_error}"
            self.error(error)
            return Result.fail(error)
        self.time += period
        self.cycles += 1
        while self._faults and self._faults[0].at_s <= self.time + 1e-12:
            self._apply(self._faults.pop(0))
        self.arm.step()
        self.valve.step(self.time)
        return OK

    def _fail_safe(self, reason: str) -> None:
        self.valve.shut()
        self.arm.drop_out(reason)

    @property
    def simulated_time_s(self) -> float | None:
        return self.time
