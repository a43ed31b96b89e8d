"""The simulated paint cell: a Drake diagram stepped in lock-step with the executor.

Diagram (``SimCell.diagram``, built by :mod:`stack.sim.diagram`; replay: :mod:`stack.sim.replay`)::

    desired_state (2n), desired_acceleration (n)      [exported inputs, set every plant step]
        └─► InverseDynamicsController ◄── plant robot state
                └─► Saturation (URDF effort limits)
                        └─► MultibodyPlant (robot + part) ─► SceneGraph ─► Meshcat (optional)

* ``MultibodyPlant`` is discrete (``DrakeSimOptions.time_step_s``, 1 ms) and holds the robot welded
  at its base pose plus the workpiece as a static visual (optionally collision) body. The
  URDFs carry no transmissions, so one ``JointActuator`` per revolute joint is added here with
  the URDF's ``effort`` as its limit; a ``Saturation`` enforces it.
* ``InverseDynamicsController`` computes τ = M(q)(a_d + kp·e + kd·ė + ki∫e) + C(q, v)v − τ_g(q)
  on a robot-only control plant (gravity included), i.e. PD on the actuators plus
  inverse-dynamics feed-forward. The control plant lacks ``unmodelled_payload_kg``, so a
  payload makes the model imperfect on purpose.
* Set-points behave like a CiA 402 drive in cyclic synchronous position mode: the target
  written in cycle k is reached at the end of the cycle (next SYNC); in between, the drive
  interpolates a cubic Hermite segment from the previous (q, q̇) target, sampled at every plant
  step, which also gives the acceleration feed-forward. The valve command written in the same
  cycle takes effect at the same instant, so paint and motion keep the planned alignment.
* Brakes: a disabled arm has every joint locked (``Joint.Lock``); enabling releases them and
  the controller holds the position it finds.

Device models (valve, cell inputs) and injected faults (:mod:`stack.sim.faults`) advance
with the plant clock; the film on the part accumulates from forward kinematics of the
simulated plant state while the simulated valve reports paint flowing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
from stack.motion.robot import RobotDescription, as_transform
from stack.motion.trajectory import ValveDelays
from stack.sim.devices import CellIOModel, ValveModel
from stack.sim.diagram import build_diagram
from stack.sim.film import FilmAccumulator
from stack.sim.options import SIM_FAULTS, DrakeSimOptions, period_fits_step
from stack.sim.replay import save_replay


def _hermite(p0, v0, p1, v1, T: float, s: np.ndarray):
    """Cubic Hermite positions, velocities, accelerations (each (len(s), n)) at s = τ/T."""
    s = np.asarray(s, float)[:, None]
    s2, s3 = s * s, s * s * s
    dp, tv0, tv1 = p0 - p1, T * v0, T * v1
    q = p1 + (2 * s3 - 3 * s2 + 1) * dp + (s3 - 2 * s2 + s) * tv0 + (s3 - s2) * tv1
    qd = (6 * s2 - 6 * s) * dp + (3 * s2 - 4 * s + 1) * tv0 + (3 * s2 - 2 * s) * tv1
    qdd = (12 * s - 6) * dp + (6 * s - 4) * tv0 + (6 * s - 2) * tv1
    return q, qd / T, qdd / (T * T)


@dataclass
class TrackingStats:
    """Drive-side tracking: |target − measured| at the end of every cycle (rad)."""

    cycles: int = 0
    max_error_rad: np.ndarray | None = None
    sum_sq_error: np.ndarray | None = None
    peak_torque_fraction: np.ndarray | None = None  # max |τ| / effort limit seen

    def rms_error_rad(self) -> np.ndarray:
        return np.sqrt(self.sum_sq_error / max(self.cycles, 1))

    def to_json(self) -> dict:
        return {
            "cycles": self.cycles,
            "max_error_rad": self.max_error_rad.tolist(),
            "rms_error_rad": self.rms_error_rad().tolist(),
            "peak_torque_fraction": self.peak_torque_fraction.tolist(),
        }


class SimCell:
    """Drake plant + controller + device models of one paint cell (see the module doc)."""

    def __init__(
        self,
        description: RobotDescription,
        base_pose=None,
        workpiece=None,
        deposition_model=None,
        film_points: np.ndarray | None = None,
        film_normals: np.ndarray | None = None,
        options: DrakeSimOptions | None = None,
        initial_q: np.ndarray | None = None,
        realtime: bool = False,
        replay: bool = False,
    ):
        """``replay``: record a Meshcat replay (when ``options.meshcat`` allows it);
        ``realtime``: the executor runs on the wall clock, so the film is laid after the run
        from the recorded TCP samples instead of in chunks inside control cycles."""
        self.desc = description
        self.sim = options or DrakeSimOptions(meshcat=False)
        self.opt = self.sim.options
        self.record_replay = bool(self.sim.meshcat and replay)
        self._deposition_chunk_s = 1e9 if realtime else self.opt.deposition_chunk_s
        self.X_WB = as_transform(base_pose)
        self.workpiece = workpiece
        self.h = float(self.sim.time_step_s)
        self.meshcat = None
        self.visualizer = None
        self._build()
        n = self.n
        self.io = CellIOModel()
        gun = description.gun
        delays = ValveDelays.resolve(gun, self.opt.valve_open_delay_s, self.opt.valve_close_delay_s)
        self.valve = ValveModel(delays.open_s, delays.close_s, self.opt.valve_monitor_margin_s)
        q0 = self.home if initial_q is None else np.asarray(initial_q, float)
        if q0.shape != (n,):
            raise ConfigError(f"initial_q needs {n} joint positions, got shape {q0.shape}")
        self.initial_q = q0
        # drive state
        self.enabled = False
        self.power = True  # False once the E-stop chain has cut drive power
        self.drive_fault: str | None = None
        self._stuck = np.zeros(n, bool)
        self._lag_tau = np.zeros(n)  # > 0 where a lag fault is active
        self._lag_y = np.zeros(n)
        self._lagging = False
        self._seg = None  # (p0, v0, p1, v1)
        self._target = (q0.copy(), np.zeros(n))
        self._pending_target = None
        self._pending_valve: bool | None = None
        self._step = 0
        self._fixed = None
        self._applied_torque = None  # controller output over the last plant step
        self.stats = TrackingStats(0, np.zeros(n), np.zeros(n), np.zeros(n))
        self._events = self._fault_events()
        # where paint comes from: this cell's valve model, or (a cell whose valve is on
        # another driver, e.g. a PLC) a callable giving that valve's reported state
        self.paint_source = None
        # film
        self.film: FilmAccumulator | None = None
        if deposition_model is not None:
            if film_points is None:
                if workpiece is None:
                    raise ConfigError("film accumulation needs film_points or a workpiece")
                film_points = workpiece.mesh.vertices
                film_normals = workpiece.vertex_normals
            if film_normals is None:
                raise ConfigError("film_points need film_normals")
            mesh = (
                workpiece.mesh if workpiece is not None and self.opt.deposition_occlusion else None
            )
            self.film = FilmAccumulator(
                deposition_model, film_points, film_normals, mesh, self._deposition_chunk_s
            )
        self._init_context()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        d = build_diagram(
            self.desc, self.X_WB, self.workpiece, self.opt, self.sim.time_step_s, self.record_replay
        )
        self.parser_warnings = d.parser_warnings
        self.diagram, self.plant, self.scene_graph, self.model = (
            d.diagram,
            d.plant,
            d.scene_graph,
            d.model,
        )
        self.control_plant, self.controller = d.control_plant, d.controller
        self.joint_names, self.joints, self.n = d.joint_names, d.joints, d.n
        self.lower, self.upper = d.lower, d.upper
        self.velocity_limits, self.acceleration_limits = d.velocity_limits, d.acceleration_limits
        self.effort_limits, self.home, self.tcp = d.effort_limits, d.home, d.tcp
        self.simulator, self.meshcat, self.visualizer = d.simulator, d.meshcat, d.visualizer
        self._in_state = self.diagram.GetInputPort("desired_state")
        self._in_accel = self.diagram.GetInputPort("desired_acceleration")
        self._out_torque = self.diagram.GetOutputPort("control_torque")

    def _init_context(self) -> None:
        root = self.simulator.get_mutable_context()
        self.context = root
        self.plant_context = self.plant.GetMyMutableContextFromRoot(root)
        self.plant.SetPositions(self.plant_context, self.model, self.initial_q)
        self.plant.SetVelocities(self.plant_context, self.model, np.zeros(self.n))
        self._fix(self.initial_q, np.zeros(self.n), np.zeros(self.n))
        for joint in self.joints:  # brakes on until the arm is enabled
            joint.Lock(self.plant_context)
        if self.visualizer is not None:
            self.visualizer.StartRecording(False)
        self.simulator.Initialize()

    def _fault_events(self) -> list[tuple[float, object]]:
        events = []
        for fault in self.sim.faults:
            if fault.kind not in SIM_FAULTS:
                raise ConfigError(f"the simulated cell cannot stage {fault.kind.value!r}")
            if fault.joint is not None:
                self.joint_index(fault.joint)  # validate early
            events.append((float(fault.at_s), fault))
        events.sort(key=lambda e: e[0])
        return events

    def joint_index(self, joint: str | int) -> int:
        if isinstance(joint, int) and not isinstance(joint, bool) and 0 <= joint < self.n:
            return joint
        if isinstance(joint, str) and joint in self.joint_names:
            return self.joint_names.index(joint)
        raise ConfigError(f"no joint {joint!r} (joints: {list(self.joint_names)})")

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        return self.context.get_time()

    def positions(self) -> np.ndarray:
        return self.plant.GetPositions(self.plant_context, self.model)

    def velocities(self) -> np.ndarray:
        return self.plant.GetVelocities(self.plant_context, self.model)

    def tcp_pose(self):
        """(position (3,), spray axis (3,)) of the simulated TCP in the cell frame."""
        X = self.plant.CalcRelativeTransform(self.plant_context, self.plant.world_frame(), self.tcp)
        return X.translation().copy(), X.rotation().matrix() @ self.desc.spray_axis

    # ------------------------------------------------------------------ drive commands
    def set_target(self, q: np.ndarray, qd: np.ndarray | None) -> None:
        """Position set-point (+ velocity feed-forward) for the next cycle."""
        qd = np.zeros(self.n) if qd is None else np.asarray(qd, float)
        self._pending_target = (np.array(q, float), qd.copy())

    def set_valve(self, open_: bool) -> None:
        """Valve command; it takes effect at the end of the current cycle (the SYNC)."""
        self._pending_valve = bool(open_)

    def valve_commanded(self) -> bool:
        """The valve command as written (pending for this cycle, or held)."""
        return self.valve.commanded if self._pending_valve is None else self._pending_valve

    def close_valve_now(self) -> None:
        """Close at once, not at the next SYNC (nobody cycles outside the control loop)."""
        self.valve.command(False, self.time)
        self._pending_valve = None

    def cut_valve_power(self) -> None:
        """The safety chain de-energises the solenoid: closed after its close delay."""
        self._pending_valve = None
        self.valve.set_power(False, self.time)
        self.valve.update(self.time + self.valve.close_delay_s)

    def inject(self, fault: FaultSpec) -> None:
        """Stage a fault (stack.hal.faults) now, as if it had been scheduled for this time."""
        if fault.kind not in SIM_FAULTS:
            raise ConfigError(f"the simulated cell cannot stage {fault.kind.value!r}")
        self._events.insert(0, (self.time, fault))
        self._fire_events(self.time)

    def enable(self) -> None:
        q = self.positions()
        self._target = (q.copy(), np.zeros(self.n))
        self._seg = None
        self._pending_target = None
        self._lag_y = q.copy()
        for i, joint in enumerate(self.joints):
            if not self._stuck[i] and joint.is_locked(self.plant_context):
                joint.Unlock(self.plant_context)
        self.enabled = True

    def disable(self) -> None:
        """Brakes on: every joint locked where it is; set-points ignored until enabled."""
        for joint in self.joints:
            if not joint.is_locked(self.plant_context):
                joint.Lock(self.plant_context)
        self.enabled = False
        self._seg = None
        self._pending_target = None

    def _fix(self, q, qd, qdd) -> None:
        """Set the exported desired-state / acceleration inputs (kept as fixed port values
        and updated in place: cheaper than a new FixValue every plant step)."""
        if not self.opt.acceleration_feedforward:
            qdd = np.zeros(self.n)
        if self._fixed is None:
            self._fixed = (
                self._in_state.FixValue(self.context, np.concatenate([q, qd])),
                self._in_accel.FixValue(self.context, qdd),
            )
        else:
            self._fixed[0].GetMutableData().get_mutable_value().SetFromVector(
                np.concatenate([q, qd])
            )
            self._fixed[1].GetMutableData().get_mutable_value().SetFromVector(qdd)

    # ------------------------------------------------------------------ stepping
    def advance(self, period_s: float) -> None:
        """Step the plant by one control period in ``time_step_s`` steps (lock-step)."""
        if not period_fits_step(period_s, self.h):
            raise ValueError(
                f"control period {period_s} s is not a multiple of the {self.h} s plant step"
            )
        steps = int(round(period_s / self.h))
        if self.enabled and self._pending_target is not None:
            p0, v0 = self._target
            p1, v1 = self._pending_target
            self._seg = (p0, v0, p1, v1)
            self._target = self._pending_target
        else:
            self._seg = None
        self._pending_target = None
        t0 = self.time
        zero = np.zeros(self.n)
        if self.enabled and self._seg is not None:
            Q, QD, QDD = _hermite(*self._seg, period_s, np.arange(steps) / steps)
        for i in range(steps):
            self._fire_events(t0 + i * self.h)
            if self.enabled and self._seg is not None:
                q, qd, qdd = Q[i], QD[i], QDD[i]
            else:
                q, qd, qdd = self._target[0], zero, zero
            if self._lagging and self.enabled:
                q, qd, qdd = self._lagged(q, qd, qdd)
            self._fix(q, qd, qdd)
            if i == steps - 1 and self.enabled:
                # what the drives apply over this step: the controller on the state at the
                # step's start and the set-point for that instant (after the step it would
                # pair the new state with the old set-point: kp x one step of motion)
                self._applied_torque = np.array(self._out_torque.Eval(self.context))
            self._step += 1
            self.simulator.AdvanceTo(self._step * self.h)
            self.valve.update(self.time)
        t_end = self.time
        self._fire_events(t_end)
        if self._pending_valve is not None:  # takes effect at the SYNC ending this cycle
            self.valve.command(self._pending_valve, t_end)
            self._pending_valve = None
        self.valve.update(t_end)
        self._supervise()
        if self.film is not None:
            p, a = self.tcp_pose()
            flowing = self.valve.flowing if self.paint_source is None else self.paint_source()
            self.film.add(t_end, p, a, bool(flowing))

    def _lagged(self, q, qd, qdd):
        on = self._lag_tau > 0
        tau = np.where(on, self._lag_tau, 1.0)
        self._lag_y = np.where(on, self._lag_y + (q - self._lag_y) * (1 - np.exp(-self.h / tau)), q)
        return (
            np.where(on, self._lag_y, q),
            np.where(on, (q - self._lag_y) / tau, qd),
            np.where(on, 0.0, qdd),
        )

    def _fire_events(self, t: float) -> None:
        if not self._events or self._events[0][0] > t + 1e-12:
            return
        while self._events and self._events[0][0] <= t + 1e-12:
            at, fault = self._events.pop(0)
            kind = getattr(fault, "kind", fault)
            if kind == FaultKind.JOINT_LAG:
                j = self.joint_index(fault.joint)
                self._lag_y[j] = self.positions()[j]
                self._lag_tau[j] = fault.time_constant_s
                self._lagging = True
            elif kind == FaultKind.JOINT_STICK:
                j = self.joint_index(fault.joint)
                self._stuck[j] = True
                if not self.joints[j].is_locked(self.plant_context):
                    self.joints[j].Lock(self.plant_context)
            elif kind == FaultKind.VALVE_STUCK_CLOSED:
                self.valve.stuck_closed = True
            elif kind == FaultKind.ESTOP:
                self.io.estop_pressed = True
                self.valve.set_power(False, at)  # the safety relay cuts the solenoid
                self._events.append((at + self.opt.estop_power_off_delay_s, "drive_power_off"))
                self._events.sort(key=lambda e: e[0])
            elif kind == "drive_power_off":
                self.power = False
                self.disable()
            elif kind == FaultKind.DOOR_OPEN:
                self.io.door_closed = False
            elif kind == FaultKind.PRESSURE_DROP:
                self.io.paint_pressure_ok = False

    def _supervise(self) -> None:
        q = self.positions()
        err = np.abs(self._target[0] - q) if self.enabled else np.zeros(self.n)
        st = self.stats
        st.cycles += 1
        np.maximum(st.max_error_rad, err, out=st.max_error_rad)
        st.sum_sq_error += err * err
        if self.enabled:
            tau = self._applied_torque
            if tau is None:
                tau = self._out_torque.Eval(self.context)
            with np.errstate(divide="ignore", invalid="ignore"):
                frac = np.where(
                    np.isfinite(self.effort_limits), np.abs(tau) / self.effort_limits, 0
                )
            np.maximum(st.peak_torque_fraction, frac, out=st.peak_torque_fraction)
        limit = self.opt.drive_following_error_rad
        if self.enabled and limit is not None and self.drive_fault is None and err.max() > limit:
            j = int(err.argmax())
            self.drive_fault = (
                f"{self.joint_names[j]}: drive following error {err[j]:.3f} rad > {limit:.3f} rad"
            )
            self.disable()  # the drive's own fault reaction: stop and brake

    # ------------------------------------------------------------------ film / replay
    def film_um(self) -> np.ndarray | None:
        if self.film is None:
            return None
        self.film.flush()
        return self.film.film_um.copy()

    def save_replay(
        self,
        path: str | Path,
        film_um: np.ndarray | None = None,
        target_um: float | None = None,
        tolerance_um: float | None = None,
    ) -> Path:
        """The Meshcat recording as a self-contained HTML file (see stack.sim.replay)."""
        if self.meshcat is None:
            raise ConfigError(
                "no Meshcat recording: build the backend with meshcat: true and a replay"
            )
        if film_um is None:
            film_um = self.film_um()
        points = None if self.film is None else self.film.points
        return save_replay(
            self.meshcat, self.visualizer, self.workpiece, points, path, film_um, target_um,
            tolerance_um,
        )  # fmt: skip

    def close(self) -> None:
        """Release the simulator, diagram and Meshcat (the film accumulator survives)."""
        if self.film is not None:
            self.film.flush()
        self.visualizer = None
        self.meshcat = None
        self.simulator = None
        self.diagram = None
        self.controller = None
        self._fixed = None
        self.context = None
        self.plant_context = None
