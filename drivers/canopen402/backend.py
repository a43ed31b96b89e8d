"""``canopen-402``: the arm on CiA 402 servo drives over CAN, behind the HAL.

Lifecycle: ``configure`` opens the bus named in the options and runs the master's
configuration (bus load, presence, identity, SDO parameters, PDO mapping read back; the
drives stay SWITCH ON DISABLED in NMT pre-operational); ``activate`` starts the nodes (NMT
operational) and brings every drive to SWITCHED ON with target = actual; in the loop
``read`` decodes the last SYNC's TPDOs, ``write`` sends the RPDOs, ``cycle`` sends the SYNC;
``enable()`` / ``disable()`` are requests the statuswords confirm some cycles later.
``deactivate`` — and ``close`` when a program ended without it — leaves every drive SWITCH
ON DISABLED and every node in ``end_nmt_state`` (pre-operational by default).

The driver knows only the wire: whatever answers on the bus as a CiA 402 drive is driven
the same way (docs/can.md).
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import ClassVar

import can
import numpy as np

from stack.errors import ConfigError
from stack.hal.checks import CheckContext, CheckItem
from stack.hal.interfaces import (
    OK,
    ArmInterface,
    ArmState,
    Backend,
    DriverContext,
    JointLimits,
    Lifecycle,
    Result,
)
from stack.motion.plant import urdf_position_limits

from . import commissioning
from .master import EDS_PATH, Cia402Master, JointDrive, MasterSettings, Refused
from .options import CanOpen402Options
from .statemachine import State
from .trace import BusTrace

TRACE_NAME = "bus_trace.log"


class CanArm(ArmInterface):
    def __init__(self, backend: CanOpen402Backend):
        self._be = backend

    @property
    def label(self) -> str:
        return "CAN arm"

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._be.joint_names

    @property
    def limits(self) -> JointLimits:
        return self._be.joint_limits

    def read(self, t: float | None = None, period: float | None = None) -> ArmState:
        be = self._be
        m = be.master
        n = len(be.joint_names)
        if m is None or be.state not in (Lifecycle.ACTIVE, Lifecycle.INACTIVE, Lifecycle.FAULT):
            return ArmState(np.zeros(n), np.zeros(n), False, f"CAN arm: {be.state}")
        if be.cyclic:
            t = be.now(t)
            m.pump(t)
            m.supervise(t)
            age = m.age_s(t)
        else:
            age = 0.0
        q = be.to_robot_order(m.positions())
        v = be.to_robot_order(m.velocities())
        return ArmState(q, v, m.enabled(), m.fault(), age)

    def write(
        self, t: float, period: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> Result:
        be = self._be
        if be.master is None or not be.cyclic:
            return Result.fail(f"CAN arm: not active ({be.state})")
        n = len(be.joint_names)
        q = np.asarray(positions, float)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            return Result.fail(f"CAN arm: set-point needs {n} finite positions")
        v = None
        if velocities is not None:
            v = np.asarray(velocities, float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                return Result.fail(f"CAN arm: velocity feed-forward needs {n} finite values")
            v = be.to_drive_order(v)
        error = be.master.write(be.now(t), be.to_drive_order(q), v)
        return Result.fail(error) if error else OK

    def enable(self) -> Result:
        be = self._be
        if be.master is None or not be.cyclic:
            return Result.fail(f"CAN arm: cannot enable while {be.state}")
        fault = be.master.fault()
        if fault:
            return Result.fail(f"CAN arm: {fault}; reset first")
        be.master.request(State.OPERATION_ENABLED)
        return OK

    def disable(self) -> Result:
        if self._be.master is not None:
            self._be.master.request(State.SWITCH_ON_DISABLED)
        return OK


class CanOpen402Backend(Backend):
    driver_name: ClassVar[str] = "canopen-402"
    provides: ClassVar[frozenset[str]] = frozenset({"arm"})
    Options: ClassVar[type[CanOpen402Options]] = CanOpen402Options

    def __init__(self, options: CanOpen402Options, context: DriverContext, joints, limits):
        desc = context.robot
        super().__init__(
            name="canopen-402",
            arm=None,
            robot_id=desc.robot_id.to_dict(),
            cell_id=context.cell_id,
        )
        self.arm = CanArm(self)
        self.options = options
        self.context = context
        self.joints: list[JointDrive] = joints
        self.joint_names = tuple(desc.joint_names)
        self.joint_limits = limits
        self._order = [self.joint_names.index(j.name) for j in joints]  # drive -> robot
        self.master: Cia402Master | None = None
        self.trace: BusTrace | None = None
        self.cyclic = False
        self._prepared = False  # activate reached the drives: they may hold torque
        self._t = 0.0
        self._last_sync_t: float | None = None
        self._t_wall = time.monotonic()
        self._trace_written: Path | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, options: CanOpen402Options, context: DriverContext) -> CanOpen402Backend:
        desc = context.robot
        names = list(desc.joint_names)
        extra = [n for n in options.joints if n not in names]
        if extra:
            raise ConfigError(
                f"hardware.arm.joints: {', '.join(extra)} not a joint of robot {desc.name} "
                f"(joints: {', '.join(names)})"
            )
        missing = [n for n in names if n not in options.joints]
        if missing:
            raise ConfigError(
                f"hardware.arm.joints: no drive for {', '.join(missing)} of robot {desc.name}: "
                f"add {missing[0]}: {{node_id: ..., counts_per_rev: ..., gear_ratio: ...}}"
            )
        # drives need finite software limits: ±pi where the URDF gives none
        lower, upper = (a.tolist() for a in urdf_position_limits(desc, missing=math.pi))
        joints = []
        for k, name in enumerate(names):
            o = options.joints[name]
            joints.append(
                JointDrive(
                    name,
                    o.node_id,
                    o.counts_per_rev,
                    o.gear_ratio,
                    o.sign,
                    o.zero_counts,
                    lower[k],
                    upper[k],
                    float(desc.velocity_limits[k]),
                    float(desc.acceleration_limits[k]),
                    o.vendor_id,
                    o.product_code,
                )
            )
        joints.sort(key=lambda j: j.node_id)
        limits = JointLimits(
            np.array(lower),
            np.array(upper),
            desc.velocity_limits.copy(),
            desc.acceleration_limits.copy(),
        )
        return cls(options, context, joints, limits)

    def to_robot_order(self, x: np.ndarray) -> np.ndarray:
        out = np.empty(len(self.joint_names))
        out[self._order] = x
        return out

    def to_drive_order(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, float)[self._order]

    def now(self, t: float | None) -> float:
        """The bus clock for a call in the coming cycle: the executor's ``t`` when it moved
        on, else the last SYNC's time + one period (the executor holds ``t`` while it cycles
        for enable / disable, but every cycle is a SYNC a period after the last)."""
        if self._last_sync_t is None:
            if t is not None:
                self._t = float(t)
        else:
            step = self.context.control_period_s
            ahead = t is not None and t > self._last_sync_t + 0.5 * step
            self._t = float(t) if ahead else self._last_sync_t + step
        self._t_wall = time.monotonic()
        return self._t

    # ------------------------------------------------------------------ lifecycle hooks
    def _configure_device(self) -> Result | None:
        opt = self.options
        period = self.context.control_period_s
        bus_kwargs = opt.bus.can_kwargs()
        try:
            bus = can.Bus(**bus_kwargs)
        except Exception as exc:  # python-can backends raise their own kinds (remote: HTTP)
            return Result.fail(
                f"canopen-402: cannot open CAN bus {opt.bus.interface}:{opt.bus.channel}: {exc}"
            )
        self.trace = BusTrace(str(opt.bus.channel), opt.bus.bitrate, self.context.lock_step)
        settings = MasterSettings(
            period_s=period,
            bitrate=opt.bus.bitrate,
            velocity_feedforward=opt.velocity_feedforward,
            heartbeat_ms=opt.heartbeat_ms,
            boot_timeout_s=opt.boot_timeout_s,
            sdo_timeout_s=opt.sdo_timeout_s,
            following_error_window_rad=math.radians(opt.following_error_window_deg),
            following_error_timeout_ms=opt.following_error_timeout_ms,
            bus_load_max=opt.bus_load_max,
            tpdo_max_age_cycles=opt.tpdo_max_age_cycles,
            velocity_margin=opt.velocity_margin,
            sync_loss_timeout_ms=opt.sync_loss_timeout_ms,
            eds=Path(opt.eds) if opt.eds else EDS_PATH,
        )
        self.master = Cia402Master(bus, self.joints, settings, self.trace)
        self.master.real_time = not self.context.lock_step
        try:
            self.master.check_bus_load()
        except Refused as exc:
            return Result.fail(f"canopen-402: {exc}")
        try:
            self.master.configure()
        except Refused as exc:
            return Result.fail(f"canopen-402: {exc}")
        return None

    def _activate_device(self) -> Result | None:
        self.master.start_notifier()
        self._prepared = True
        try:
            self.master.prepare()
        except Refused as exc:
            return Result.fail(f"canopen-402: {exc}")
        self.master.start_cyclic(self._t)
        self.cyclic = True
        return None

    def cycle(self, t: float, period: float) -> Result:
        if self.master is None or not self.cyclic:
            return Result.fail(f"canopen-402: cannot cycle while {self.state}")
        t = self.now(t)
        # answers that came since the last read() belong to the last SYNC: decoded before
        # the next one goes out (a cycle without a read in between, the stop's), never
        # taken for answers to it
        self.master.pump(t)
        if not self.master.written:  # a cycle without write(): the held set-point
            self.master.write(t, None, None)
        # A bus that refuses frames is the arm's fault (ArmState.fault, failed write()); the
        # period goes on, so a stop keeps cycling and the frames go out once the bus takes
        # them again (the drives' own SYNC watchdog stops them if it never does).
        self.master.sync(t)
        self._last_sync_t = t
        return OK

    def _leave_cyclic(self) -> None:
        """Back to the blocking phase: the master's notifier on."""
        if not self.cyclic:
            return
        self.cyclic = False
        self.master.start_notifier()

    def _shut_down(self) -> list[str]:
        """Every drive SWITCH ON DISABLED, every node to ``end_nmt_state`` (blocking)."""
        m = self.master
        m.request(State.SWITCH_ON_DISABLED)
        self._leave_cyclic()
        m.start_notifier()
        self._prepared = False
        return m.shut_down(self.options.end_nmt_state.upper())

    def _deactivate_device(self) -> Result | None:
        if self.master is None:
            return None
        errors = self._shut_down()
        self._write_trace()
        return Result.fail(f"canopen-402: {'; '.join(errors)}") if errors else None

    def _reset_device(self) -> Result | None:
        if self.master is not None:
            self.master.clear_faults()
            self._leave_cyclic()
        return None

    def _fail_safe(self, reason: str) -> None:
        """Quick stop every drive now (RPDO controlword + SYNC), then hold the request."""
        m = self.master
        if m is None:
            return
        m.request(State.SWITCH_ON_DISABLED)
        if self.cyclic:
            with contextlib.suppress(Exception):
                m.write(self._t, m.positions(), None)
                m.sync(self._t)

    def _close_device(self) -> None:
        m = self.master
        if m is not None:
            if self._prepared:  # never deactivated (activate refused, a crash): end it here
                with contextlib.suppress(Exception):
                    self._shut_down()
            elif m.nodes and not m.shut_down_sent and self.options.end_nmt_state == "stopped":
                with contextlib.suppress(Exception):  # configured only: pre-operational already
                    for node in m.nodes:
                        node.nmt.state = "STOPPED"
            self.cyclic = False
            with contextlib.suppress(Exception):
                self._write_trace()
            with contextlib.suppress(Exception):
                m.close()
        self.master = None

    # ------------------------------------------------------------------ deploy check
    @classmethod
    def transport_checks(cls, options: CanOpen402Options, context: CheckContext) -> list[CheckItem]:
        return commissioning.transport_checks(options, context)

    def commissioning_checks(self, context: CheckContext) -> list[CheckItem]:
        return commissioning.checks(self, context)

    def manifest_entries(self) -> dict:
        return commissioning.manifest_entries(self)

    # ------------------------------------------------------------------ reporting
    def _write_trace(self) -> Path | None:
        log_dir = self.context.log_dir
        if not self.options.trace or self.trace is None or log_dir is None:
            return None
        self._trace_written = self.trace.write(Path(log_dir) / TRACE_NAME)
        return self._trace_written

    def run_report(self) -> dict:
        """``bus_trace`` (file in the run directory) and per joint the measured following
        error and TPDO age, for run.json."""
        if self.master is None:
            return {}
        path = self._write_trace()
        return {
            "bus_trace": path.name if path else None,
            "bus": {**self.options.bus.model_dump(), "load_worst_case": self.master.bus_load},
            "trace_frames": len(self.trace) if self.trace else 0,
            "joints": self.master.report(),
        }
