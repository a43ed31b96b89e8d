"""``drake-sim``: the HAL backend of the Drake-simulated cell (:class:`stack.sim.cell.SimCell`).

Lifecycle: ``configure`` builds the diagram (robot, part, controller, devices), ``activate``
makes the parts controllable, the executor then cycles read → write → ``cycle(period)``
(one lock-step advance of the simulator), ``deactivate`` closes the valve and brakes the
arm, ``close`` releases the simulator and Meshcat. Device trouble never raises inside the
loop: it shows as ``fault`` texts in the states and as failed :class:`Result` values.

Arm choices (documented in docs/sim.md): ``disable()`` engages the brakes (every joint locked
in the plant) and reports ``enabled=False``; set-points written while disabled are refused.
The simulated drives fault on their own following-error window
(``options.drive_following_error_rad``) and then brake.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import BaseModel

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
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
    first_line,
)
from stack.hal.protocols import SimulatedValveState
from stack.motion.robot import RobotDescription, load_robot_description
from stack.sim.cell import SimCell
from stack.sim.options import DrakeSimOptions


class SimArm(ArmInterface):
    """Position-controlled simulated arm (PD + inverse dynamics on the Drake plant)."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    @property
    def label(self) -> str:
        return "sim arm"

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._be.joint_names

    @property
    def limits(self) -> JointLimits:
        return self._be.joint_limits

    def read(self, t: float | None = None, period: float | None = None) -> ArmState:
        cell = self._be.cell
        if cell is None:
            n = len(self.joint_names)
            return ArmState(np.zeros(n), np.zeros(n), False, "simulator not configured")
        return ArmState(
            cell.positions().copy(), cell.velocities().copy(), cell.enabled, cell.drive_fault
        )

    def write(
        self, t: float, period: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> Result:
        cell = self._be.cell
        if cell is None or self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"sim arm: not active ({self.state})")
        if not cell.enabled:
            return Result.fail("sim arm: drives disabled, set-point refused")
        q = np.asarray(positions, float)
        if q.shape != (cell.n,) or not np.all(np.isfinite(q)):
            return Result.fail(f"sim arm: set-point needs {cell.n} finite positions")
        if velocities is not None:
            v = np.asarray(velocities, float)
            if v.shape != (cell.n,) or not np.all(np.isfinite(v)):
                return Result.fail(f"sim arm: velocity feed-forward needs {cell.n} finite values")
        cell.set_target(q, velocities)
        return OK

    def enable(self) -> Result:
        """Brakes released at once: the simulated drive confirms in the same cycle."""
        cell = self._be.cell
        if cell is None or self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"sim arm: cannot enable while {self.state}")
        if cell.drive_fault:
            return Result.fail(f"sim arm: drive fault ({cell.drive_fault}); reset first")
        if not cell.power:
            return Result.fail("sim arm: drives have no power (E-stop chain open)")
        cell.enable()
        return OK

    def disable(self) -> Result:
        if self._be.cell is not None:
            self._be.cell.disable()
        return OK

    def _on_deactivate(self) -> None:
        self.disable()

    def _on_error(self, reason: str) -> None:
        self.disable()

    def _on_reset(self) -> None:
        if self._be.cell is not None:
            self._be.cell.drive_fault = None


class SimValve(ValveInterface):
    """Simulated spray valve: reported ``open`` lags the command by the valve delays."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    @property
    def label(self) -> str:
        return "sim valve"

    def read(self, t: float | None = None, period: float | None = None) -> ValveState:
        cell = self._be.cell
        if cell is None:
            return ValveState(False, False, fault="simulator not configured")
        v = cell.valve
        return ValveState(
            commanded_open=cell.valve_commanded(),
            open=v.flowing,
            flow_setpoint=v.flow_setpoint,
            atomising_air_setpoint=v.atomising_air_setpoint,
            fault=v.fault,
        )

    def write(self, t: float, period: float, open_: bool) -> Result:
        cell = self._be.cell
        if cell is None:
            return Result.fail("sim valve: simulator not configured")
        if open_ and self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"sim valve: cannot open while {self.state}")
        cell.set_valve(bool(open_))
        if not open_ and not (self.state is self._be.state is Lifecycle.ACTIVE):
            cell.close_valve_now()  # outside the loop nobody cycles: closed is closed now
        return OK

    def set_flow(self, flow: float | None = None, atomising_air: float | None = None) -> Result:
        cell = self._be.cell
        if cell is None:
            return Result.fail("sim valve: simulator not configured")
        for name, value in (("flow", flow), ("atomising air", atomising_air)):
            if value is not None and not 0.0 <= value <= 1.0:
                return Result.fail(f"sim valve: {name} set-point {value} outside [0, 1]")
        cell.valve.flow_setpoint = flow
        cell.valve.atomising_air_setpoint = atomising_air
        return OK

    def _on_deactivate(self) -> None:
        if self._be.cell is not None:
            self._be.cell.close_valve_now()

    def _on_error(self, reason: str) -> None:
        if self._be.cell is not None:
            self._be.cell.close_valve_now()

    def _on_reset(self) -> None:
        if self._be.cell is not None:
            self._be.cell.valve.reset()


class SimCellIO(CellIOInterface):
    """Simulated safety inputs (E-stop, door, paint pressure), driven by injected faults or
    by :meth:`DrakeSimBackend.press_estop` and friends."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    @property
    def label(self) -> str:
        return "sim cell I/O"

    def read(self, t: float | None = None, period: float | None = None) -> CellInputs:
        cell = self._be.cell
        if cell is None:
            return CellInputs(False, False, False, fault="simulator not configured")
        io = cell.io
        return CellInputs(io.estop_pressed, io.door_closed, io.paint_pressure_ok)


class DrakeSimBackend(Backend):
    """A whole simulated cell behind the HAL (see the module doc and docs/sim.md)."""

    driver_name: ClassVar[str] = "drake-sim"
    provides: ClassVar[frozenset[str]] = frozenset({"arm", "valve", "io"})
    Options: ClassVar[type[BaseModel]] = DrakeSimOptions

    def __init__(
        self,
        description: RobotDescription,
        base_pose=None,
        workpiece=None,
        deposition_model=None,
        film_points: np.ndarray | None = None,
        film_normals: np.ndarray | None = None,
        options: DrakeSimOptions | None = None,
        cell_id: dict | None = None,
        initial_q: np.ndarray | None = None,
        realtime: bool = False,
        replay: bool = False,
    ):
        super().__init__(
            name="drake-sim",
            robot_id=description.robot_id.to_dict(),
            cell_id=dict(cell_id or {}),
        )
        self.arm, self.valve, self.io = SimArm(self), SimValve(self), SimCellIO(self)
        self.description = description
        self.options = options or DrakeSimOptions(meshcat=False)
        self._cell_args = dict(
            base_pose=base_pose,
            workpiece=workpiece,
            deposition_model=deposition_model,
            film_points=film_points,
            film_normals=film_normals,
            initial_q=initial_q,
            realtime=realtime,
            replay=replay,
        )
        self.cell: SimCell | None = None
        self._film = None  # kept after close()
        self._closed_time_s: float | None = None
        self._paint_valve: ValveInterface | None = None
        self.joint_names: tuple[str, ...] = tuple(description.joint_names)
        n = len(self.joint_names)
        self.joint_limits = JointLimits(
            np.full(n, -np.inf),
            np.full(n, np.inf),
            description.velocity_limits,
            description.acceleration_limits,
        )

    @classmethod
    def create(cls, options: DrakeSimOptions, context: DriverContext) -> DrakeSimBackend:
        initial_q = context.initial_q
        if options.start_q_deg is not None:
            n = len(context.robot.joint_names)
            if len(options.start_q_deg) != n:
                raise ConfigError(
                    f"sim.start_q_deg: needs {n} angles, got {len(options.start_q_deg)}"
                )
            initial_q = np.radians(options.start_q_deg)
        elif options.start == "home":
            initial_q = None
        return cls(
            context.robot,
            context.base_pose,
            context.workpiece,
            context.deposition_model,
            context.film_points,
            context.film_normals,
            options,
            context.cell_id,
            initial_q,
            realtime=not context.simulated_time,
            replay=context.replay,
        )

    # ------------------------------------------------------------------ lifecycle hooks
    def _configure_device(self) -> Result | None:
        if self.cell is not None:
            return None
        try:
            self.cell = SimCell(self.description, options=self.options, **self._cell_args)
        except ConfigError as exc:
            return Result.fail(f"drake-sim: {exc}")
        c = self.cell
        self.joint_names = c.joint_names
        self.joint_limits = JointLimits(
            c.lower.copy(), c.upper.copy(), c.velocity_limits.copy(), c.acceleration_limits.copy()
        )
        if self._paint_valve is not None:
            c.paint_source = self._paint_source(self._paint_valve)
        return None

    def _paint_source(self, valve: ValveInterface):
        """What the film follows when the valve is on another driver: that driver's
        simulated valve (``simulated_open(t)``, its real state at the end of this step) when
        it has one, else the valve state it reports."""
        real = valve.simulated_open if isinstance(valve, SimulatedValveState) else None

        def flowing() -> bool:
            state = real(self.cell.time) if real is not None else None
            return valve.read().open if state is None else state

        return flowing

    def _deactivate_device(self) -> None:
        if self.cell is not None and self.cell.film is not None:
            self.cell.film.flush()

    def _fail_safe(self, reason: str) -> None:
        """A simulator that faulted (it cannot step any more) is a cell whose controller
        died: the safety chain de-energises the valve solenoid (it closes after its close
        delay) and the drives drop out with brakes on, as a real cell would."""
        cell = self.cell
        if cell is None:
            return
        try:
            cell.cut_valve_power()
        finally:
            cell.disable()

    def _close_device(self) -> None:
        """Drop the simulator and Meshcat (its web server stops); the film stays readable."""
        if self.cell is not None:
            self._closed_time_s = self.cell.time
            self._film = self.cell.film
            self.cell.close()
            self.cell = None

    def bind(self, cell) -> None:
        """A cell whose valve is on another driver (a PLC): paint is laid from that valve's
        reported state, so the film shows what the real valve did."""
        if cell.valve is not self.valve:
            self._paint_valve = cell.valve
            if self.cell is not None:
                self.cell.paint_source = self._paint_source(cell.valve)

    def cycle(self, t: float, period: float) -> Result:
        if self.cell is None or self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"drake-sim: cannot cycle while {self.state}")
        try:
            self.cell.advance(period)
        except Exception as exc:  # a solver failure must not fly through the control loop
            error = f"drake-sim: {first_line(exc)}"
            self.error(error)
            return Result.fail(error)
        return OK

    @property
    def simulated_time_s(self) -> float | None:
        return self._closed_time_s if self.cell is None else self.cell.time

    # ------------------------------------------------------------------ simulation extras
    def film_um(self) -> np.ndarray | None:
        """Film (µm) deposited so far at the film points (None without a deposition model)."""
        film = self._film if self.cell is None else self.cell.film
        if film is None:
            return None
        film.flush()
        return film.film_um.copy()

    @property
    def film_points(self) -> np.ndarray | None:
        film = self._film if self.cell is None else self.cell.film
        return None if film is None else film.points

    def simulated_spray_time_s(self) -> float:
        """Time the simulated valve let paint through, as the film accumulator saw it."""
        film = self._film if self.cell is None else self.cell.film
        if film is None:
            return 0.0
        film.flush()
        return film.spray_time_s

    def tracking(self) -> dict:
        """Drive-side tracking statistics (rad) and peak torque / effort limit per joint."""
        if self.cell is None:
            return {}
        return {"joint_names": list(self.joint_names), **self.cell.stats.to_json()}

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Simulated TCP position and spray axis in the cell frame."""
        return self.cell.tcp_pose()

    def press_estop(self) -> None:
        self.cell.inject(FaultSpec(kind=FaultKind.ESTOP, at_s=self.cell.time))

    def open_door(self) -> None:
        self.cell.inject(FaultSpec(kind=FaultKind.DOOR_OPEN, at_s=self.cell.time))

    def save_replay(
        self,
        path: str | Path,
        film_um: np.ndarray | None = None,
        target_um: float | None = None,
        tolerance_um: float | None = None,
    ) -> Path | None:
        """Self-contained HTML replay; None when the cell records none (``meshcat: false``)."""
        if self.cell is None:
            raise ConfigError("drake-sim: not configured, nothing to replay")
        if not self.cell.record_replay:
            return None
        return self.cell.save_replay(path, film_um, target_um, tolerance_um)


def create_backend(
    robot: str | Path | RobotDescription,
    base_pose=None,
    workpiece=None,
    deposition_model=None,
    film_points: np.ndarray | None = None,
    film_normals: np.ndarray | None = None,
    options: DrakeSimOptions | None = None,
    cell_id: dict | str | None = None,
    initial_q: np.ndarray | None = None,
    configure: bool = True,
    activate: bool = True,
    replay: bool = False,
) -> DrakeSimBackend:
    """The ``drake-sim`` backend, configured and activated unless told otherwise.

    ``robot``: a ``robot.yaml`` path or a :class:`RobotDescription`. ``base_pose``: robot
    base in the cell frame (see :func:`stack.motion.robot.as_transform`). ``workpiece``: a
    :class:`stack.surface.workpiece.Workpiece` (visual body; collision with
    ``options.workpiece_collision``). ``deposition_model`` + ``film_points`` /
    ``film_normals``: where film accumulates (default: all workpiece vertices with their
    normals). ``cell_id``: a mapping (or just a name) preflight compares with the
    trajectory's cell. ``initial_q``: starting joint positions in ``arm.joint_names`` order
    (default: the robot's home). ``replay``: record a Meshcat replay (with ``options.meshcat``).
    Raises :class:`ConfigError` if the cell cannot be built.
    """
    desc = robot if isinstance(robot, RobotDescription) else load_robot_description(robot)
    if isinstance(cell_id, str):
        cell_id = {"name": cell_id}
    backend = DrakeSimBackend(
        desc,
        base_pose,
        workpiece,
        deposition_model,
        film_points,
        film_normals,
        options,
        cell_id,
        initial_q,
        replay=replay,
    )
    if configure:
        result = backend.configure()
        if not result:
            raise ConfigError(result.error)
        if activate:
            result = backend.activate()
            if not result:
                raise ConfigError(result.error)
    return backend
