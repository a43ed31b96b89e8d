"""``drake-sim``: the HAL backend of the Drake-simulated cell (:class:`stack.sim.cell.SimCell`).

Lifecycle: ``configure`` builds the diagram (robot, part, controller, devices), ``activate``
makes the parts controllable, the executor then cycles read → write → ``cycle(period)``
(one lock-step advance of the simulator), ``deactivate`` closes the valve and brakes the
arm, ``close`` releases the simulator and Meshcat. Device trouble never raises inside the
loop: it shows as ``fault`` texts in the states and as failed :class:`Result` values.

Arm choices (documented in docs/sim.md): ``disable()`` engages the brakes (every joint locked
in the plant) and reports ``enabled=False``; set-points written while disabled are refused.
The simulated drives fault on their own following-error window
(``SimOptions.drive_following_error_rad``) and then brake.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.hal.interfaces import (
    OK,
    ArmInterface,
    ArmState,
    Backend,
    CellInputs,
    CellIOInterface,
    JointLimits,
    Lifecycle,
    Result,
    ValveInterface,
    ValveState,
)
from stack.motion.robot import RobotDescription, load_robot_description
from stack.sim.cell import SimCell
from stack.sim.options import SimOptions


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class SimArm(ArmInterface):
    """Position-controlled simulated arm (PD + inverse dynamics on the Drake plant)."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    @property
    def _cell(self) -> SimCell:
        return self._be.cell

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._be.joint_names

    @property
    def limits(self) -> JointLimits:
        return self._be.joint_limits

    def read(self) -> ArmState:
        cell = self._be.cell
        if cell is None:
            n = len(self.joint_names)
            return ArmState(np.zeros(n), np.zeros(n), False, "simulator not configured")
        return ArmState(
            cell.positions().copy(), cell.velocities().copy(), cell.enabled, cell.drive_fault
        )

    def write(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> Result:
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

    def deactivate(self) -> Result:
        self.disable()
        return super().deactivate()

    def reset(self) -> Result:
        cell = self._be.cell
        if cell is not None:
            cell.drive_fault = None
        return super().reset()


class SimValve(ValveInterface):
    """Simulated spray valve: reported ``open`` lags the command by the valve delays."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    def read(self) -> ValveState:
        cell = self._be.cell
        if cell is None:
            return ValveState(False, False, fault="simulator not configured")
        v = cell.valve
        pending = cell._pending_valve
        return ValveState(
            commanded_open=v.commanded if pending is None else pending,
            open=v.flowing,
            flow_setpoint=v.flow_setpoint,
            atomising_air_setpoint=v.atomising_air_setpoint,
            fault=v.fault,
        )

    def write(self, open_: bool) -> Result:
        cell = self._be.cell
        if cell is None:
            return Result.fail("sim valve: simulator not configured")
        if open_ and self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"sim valve: cannot open while {self.state}")
        cell.set_valve(bool(open_))
        if not open_ and not (self.state is self._be.state is Lifecycle.ACTIVE):
            # outside the loop nobody cycles: close at once so 'closed' is really closed
            cell.valve.command(False, cell.time)
            cell._pending_valve = None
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

    def deactivate(self) -> Result:
        result = super().deactivate()
        self.write(False)
        return result

    def reset(self) -> Result:
        if self._be.cell is not None:
            self._be.cell.valve.reset()
        return super().reset()


class SimCellIO(CellIOInterface):
    """Simulated safety inputs (E-stop, door, paint pressure), driven by injected faults or
    by :meth:`DrakeSimBackend.press_estop` and friends."""

    def __init__(self, backend: DrakeSimBackend):
        self._be = backend

    def read(self) -> CellInputs:
        cell = self._be.cell
        if cell is None:
            return CellInputs(False, False, False, fault="simulator not configured")
        io = cell.io
        return CellInputs(io.estop_pressed, io.door_closed, io.paint_pressure_ok)


class DrakeSimBackend(Backend):
    """A whole simulated cell behind the HAL (see the module doc and docs/sim.md)."""

    def __init__(
        self,
        description: RobotDescription,
        base_pose=None,
        workpiece=None,
        deposition_model=None,
        film_points: np.ndarray | None = None,
        film_normals: np.ndarray | None = None,
        options: SimOptions | None = None,
        cell_id: dict | None = None,
        initial_q: np.ndarray | None = None,
    ):
        super().__init__(
            name="drake-sim",
            robot_id=description.robot_id.to_dict(),
            cell_id=dict(cell_id or {}),
        )
        self.arm, self.valve, self.io = SimArm(self), SimValve(self), SimCellIO(self)
        self.description = description
        self.options = options or SimOptions()
        self._cell_args = dict(
            base_pose=base_pose,
            workpiece=workpiece,
            deposition_model=deposition_model,
            film_points=film_points,
            film_normals=film_normals,
            initial_q=initial_q,
        )
        self.cell: SimCell | None = None
        self._film = None  # kept after close()
        self._closed_time_s: float | None = None
        self.joint_names: tuple[str, ...] = tuple(description.joint_names)
        n = len(self.joint_names)
        self.joint_limits = JointLimits(
            np.full(n, -np.inf),
            np.full(n, np.inf),
            description.velocity_limits,
            description.acceleration_limits,
        )

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> Result:
        if self.cell is None:
            try:
                self.cell = SimCell(self.description, options=self.options, **self._cell_args)
            except ConfigError as exc:
                self.state = Lifecycle.FAULT
                return Result.fail(f"drake-sim: {exc}")
            c = self.cell
            self.joint_names = c.joint_names
            self.joint_limits = JointLimits(
                c.lower.copy(),
                c.upper.copy(),
                c.velocity_limits.copy(),
                c.acceleration_limits.copy(),
            )
        return super().configure()

    def deactivate(self) -> Result:
        result = super().deactivate()
        if self.cell is not None and self.cell.film is not None:
            self.cell.film.flush()
        return result

    def reset(self) -> Result:
        for part in self.parts():
            part.reset()
        self.state = Lifecycle.INACTIVE if self.cell is not None else Lifecycle.UNCONFIGURED
        return OK

    def cycle(self, period_s: float) -> Result:
        if self.cell is None or self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"drake-sim: cannot cycle while {self.state}")
        try:
            self.cell.advance(period_s)
        except Exception as exc:  # a solver failure must not fly through the control loop
            self.state = Lifecycle.FAULT
            self._fail_safe()
            return Result.fail(f"drake-sim: {_first_line(exc)}")
        return OK

    def _fail_safe(self) -> None:
        """A simulator that cannot step any more is a cell whose controller died: the
        safety chain de-energises the valve solenoid (it closes after its close delay) and
        the drives drop out with brakes on, as a real cell would without a controller."""
        cell = self.cell
        with contextlib.suppress(Exception):
            cell._pending_valve = None
            cell.valve.set_power(False, cell.time)
            cell.valve.update(cell.time + cell.valve.close_delay_s)
        with contextlib.suppress(Exception):
            cell.disable()

    def close(self) -> None:
        """Drop the simulator and Meshcat (its web server stops); the film stays readable."""
        if self.cell is not None:
            self._closed_time_s = self.cell.time
            self._film = self.cell.film
            self.cell.close()
            self.cell = None
        for part in self.parts():
            part.state = Lifecycle.UNCONFIGURED
        self.state = Lifecycle.UNCONFIGURED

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
        self._io_event("estop")

    def open_door(self) -> None:
        self._io_event("door")

    def _io_event(self, which: str) -> None:
        from stack.sim.faults import DoorOpen, EStop

        fault = EStop(self.cell.time) if which == "estop" else DoorOpen(self.cell.time)
        self.cell._events.insert(0, (self.cell.time, fault))
        self.cell._fire_events(self.cell.time)

    def save_replay(
        self,
        path: str | Path,
        film_um: np.ndarray | None = None,
        target_um: float | None = None,
        tolerance_um: float | None = None,
    ) -> Path:
        """Self-contained HTML replay (needs ``SimOptions(meshcat=True)``); see SimCell."""
        if self.cell is None:
            raise ConfigError("drake-sim: not configured, nothing to replay")
        return self.cell.save_replay(path, film_um, target_um, tolerance_um)


def create_backend(
    robot: str | Path | RobotDescription,
    base_pose=None,
    workpiece=None,
    deposition_model=None,
    film_points: np.ndarray | None = None,
    film_normals: np.ndarray | None = None,
    options: SimOptions | None = None,
    cell_id: dict | str | None = None,
    initial_q: np.ndarray | None = None,
    configure: bool = True,
    activate: bool = True,
) -> DrakeSimBackend:
    """The ``drake-sim`` backend, configured and activated unless told otherwise.

    ``robot``: a ``robot.yaml`` path or a :class:`RobotDescription`. ``base_pose``: robot
    base in the cell frame (see :func:`stack.motion.robot.as_transform`). ``workpiece``: a
    :class:`stack.surface.workpiece.Workpiece` (visual body; collision with
    ``options.workpiece_collision``). ``deposition_model`` + ``film_points`` /
    ``film_normals``: where film accumulates (default: all workpiece vertices with their
    normals). ``cell_id``: a mapping (or just a name) preflight compares with the
    trajectory's cell. ``initial_q``: starting joint positions in ``arm.joint_names`` order
    (default: the robot's home). Raises :class:`ConfigError` if the cell cannot be built.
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
