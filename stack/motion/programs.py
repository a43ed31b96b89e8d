"""Motion programs that are not planned from the part: the cosine joint move (the executor's
approach, deploy's reduced-speed moves), a program at a speed override, the valve test.

Shared by the executor (stack/hal/executor.py) and ``spraystack deploy``, so a move to the
start is the same motion wherever it is made. Every program is sampled at the control
period, like a planned trajectory.
"""

from __future__ import annotations

import math

import numpy as np

from stack.motion.trajectory import TrajectoryFile, ValveEvent, valve_command


def cosine_duration(
    dq: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray | None = None
) -> float:
    """The shortest duration of a cosine move by ``dq`` that keeps every joint within
    ``velocity`` (and ``acceleration``): its peak speed is π|dq| / 2T, its peak acceleration
    π²|dq| / 2T²."""
    dq = np.abs(np.asarray(dq, float))
    duration = float(np.max(dq * math.pi / (2 * np.asarray(velocity, float))))
    if acceleration is not None:
        a = np.asarray(acceleration, float)
        duration = max(duration, float(np.max(np.sqrt(dq * math.pi**2 / (2 * a)))))
    return duration


def cosine_joint_move(
    q0: np.ndarray, q1: np.ndarray, period_s: float, duration_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, q, qd)`` of q(τ) = q0 + ½(1 − cos πτ)(q1 − q0), τ = t / T, sampled every
    ``period_s``; T is ``duration_s`` rounded up to whole periods. It starts and stops at
    rest, and the last sample is ``q1`` exactly."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dq = q1 - q0
    n = max(int(math.ceil(duration_s / period_s)), 1)
    T = n * period_s
    t = np.arange(n + 1) * period_s
    tau = t / T
    q = q0 + np.outer(0.5 * (1 - np.cos(math.pi * tau)), dq)
    qd = np.outer(0.5 * math.pi / T * np.sin(math.pi * tau), dq)
    q[-1], qd[-1] = q1, 0.0
    return t, q, qd


def approach_path(
    start: np.ndarray, goal: np.ndarray, velocity: np.ndarray, period_s: float
) -> np.ndarray:
    """The executor's approach: a cosine joint move whose joints stay within ``velocity``,
    at least one period long; the positions (K, n)."""
    duration = max(cosine_duration(np.asarray(goal) - np.asarray(start), velocity), period_s)
    return cosine_joint_move(start, goal, period_s, duration)[1]


def reduced_speed_move(
    model,
    robot,
    q0,
    q1,
    period_s: float,
    tcp_mm_s: float,
    joint_fraction: float,
    like: TrajectoryFile,
) -> TrajectoryFile | None:
    """A cosine joint move q0 → q1 (to the program's start, to a safe pose) whose TCP speed
    stays ≤ ``tcp_mm_s`` and whose joint speeds and accelerations stay ≤ ``joint_fraction``
    × the ``robot``'s limits; the valve shut throughout. ``model``: the robot model (TCP
    kinematics); ``like``: the program it leads to (robot, joints, cell, valve delays).
    None when the arm is already there."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dq = q1 - q0
    if np.max(np.abs(dq)) < 1e-5:
        return None
    duration = cosine_duration(
        dq,
        np.asarray(robot.velocity_limits, float) * joint_fraction,
        np.asarray(robot.acceleration_limits, float) * joint_fraction,
    )
    s = np.linspace(0.0, 1.0, 201)
    pts, _ = model.tcp_points_axes(q0 + np.outer(0.5 * (1 - np.cos(math.pi * s)), dq))
    dp_ds = np.linalg.norm(np.diff(pts, axis=0), axis=1).max() * (len(s) - 1)
    # the peak of ds/dt is π / 2T: keep |dp/ds| times that under 90 % of the limit
    t_tcp = dp_ds * math.pi / 2 / (0.9 * tcp_mm_s * 1e-3)
    t, q, qd = cosine_joint_move(q0, q1, period_s, max(duration, t_tcp, 0.2))
    _, vel = model.tcp_motion(q, qd)
    speed = float(np.linalg.norm(vel, axis=1).max() * 1e3)
    return TrajectoryFile(
        robot=like.robot,
        joint_names=like.joint_names,
        control_period_s=period_s,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=np.zeros(len(t), bool),
        valve_events=[],
        cell=dict(like.cell),
        planning={"kind": "reduced-speed move", "max_tcp_speed_mm_s": speed},
        valve_delays=like.valve_delays,
    )


def time_scaled(traj: TrajectoryFile, fraction: float, lock_valve: bool) -> TrajectoryFile:
    """The program at ``fraction`` of its speed (a speed override): a uniform time scaling
    (t' = t / fraction, q'(t') = q(t' · fraction), q̇' = fraction · q̇), the valve events
    scaled with it. With ``lock_valve`` the events are kept in
    ``planning['locked_valve_events']`` only: the executor sends no open command at all."""
    dt = traj.control_period_s
    T = traj.duration_s / fraction
    n = int(math.ceil(T / dt - 1e-9))
    t = np.arange(n + 1) * dt
    src = np.minimum(t * fraction, traj.duration_s)
    q = np.column_stack([np.interp(src, traj.time_s, traj.q[:, j]) for j in range(traj.q.shape[1])])
    qd = fraction * np.column_stack(
        [np.interp(src, traj.time_s, traj.qd[:, j]) for j in range(traj.qd.shape[1])]
    )
    q[-1], qd[-1] = traj.q[-1], 0.0 * traj.qd[-1]
    events = [
        ValveEvent(e.time_s / fraction, e.open, e.stroke, e.paint_edge_time_s / fraction)
        for e in traj.valve_events
    ]
    valve = valve_command(t, events)
    planning = {**traj.planning, "speed_override": fraction}
    if lock_valve:
        planning["locked_valve_events"] = [e.to_dict() for e in events]
        events, valve = [], np.zeros(len(t), bool)
    return TrajectoryFile(
        robot=traj.robot,
        joint_names=traj.joint_names,
        control_period_s=dt,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=valve,
        valve_events=events,
        cell=dict(traj.cell),
        planning=planning,
        valve_delays=traj.valve_delays,
    )


def valve_test(like: TrajectoryFile, q, open_s: float) -> TrajectoryFile:
    """Stand still at ``q`` (a safe pose, the gun pointing away from the part); open the
    valve for ``open_s`` and close it again, each command confirmed by the executor."""
    dt = like.control_period_s
    d = like.valve_delays
    t_open = 0.2
    t_close = t_open + open_s
    n = int(math.ceil((t_close + d.close_s + 0.3) / dt))
    t = np.arange(n + 1) * dt
    events = [
        ValveEvent(t_open, True, 0, t_open + d.open_s),
        ValveEvent(t_close, False, 0, t_close + d.close_s),
    ]
    return TrajectoryFile(
        robot=like.robot,
        joint_names=like.joint_names,
        control_period_s=dt,
        time_s=t,
        q=np.tile(np.asarray(q, float), (len(t), 1)),
        qd=np.zeros((len(t), len(q))),
        valve_open=valve_command(t, events),
        valve_events=events,
        cell=dict(like.cell),
        planning={  # the production paint and air set-points
            "kind": "valve test",
            "open_s": open_s,
            "paint_setpoints": like.planning.get("paint_setpoints"),
        },
        valve_delays=d,
    )
