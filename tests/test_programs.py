"""stack.motion.programs: the motion programs shared by the executor and deploy, checked by
finite differences and forward kinematics of the sampled motion (not by the formulas the
programs are built from)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.motion.programs import (
    approach_path,
    cosine_duration,
    cosine_joint_move,
    reduced_speed_move,
    time_scaled,
    valve_test,
)


@pytest.mark.parametrize("seed", range(5))
def test_the_cosine_move_starts_and_stops_at_rest_within_its_limits(seed):
    rng = np.random.default_rng(seed)
    q0, q1 = rng.uniform(-2, 2, 6), rng.uniform(-2, 2, 6)
    v, a = rng.uniform(0.2, 2.0, 6), rng.uniform(0.5, 5.0, 6)
    dt = 0.004
    t, q, qd = cosine_joint_move(q0, q1, dt, cosine_duration(q1 - q0, v, a))
    assert np.allclose(np.diff(t), dt) and t[0] == 0
    assert (q[0] == q0).all() and (q[-1] == q1).all()
    assert np.abs(qd[[0, -1]]).max() < 1e-12
    speed = np.diff(q, axis=0) / dt  # mean speed over each period: never above the peak
    assert (np.abs(speed) <= v * (1 + 1e-9)).all()
    acc = np.diff(q, 2, axis=0) / dt**2
    assert (np.abs(acc) <= a * (1 + 1e-3)).all()
    # the limiting joint reaches its bound (the duration is the shortest one)
    assert max(np.max(np.abs(speed) / v), np.max(np.abs(acc) / a)) > 0.97
    # the velocities given with the samples are the derivative of the positions
    mid = 0.5 * (qd[1:] + qd[:-1])
    assert np.allclose(mid, speed, atol=1e-3 * np.abs(speed).max())


def test_the_executor_approach_is_the_cosine_move_at_least_one_period_long():
    start, goal, v = np.zeros(3), np.array([0.3, -0.1, 0.0]), np.full(3, 0.5)
    path = approach_path(start, goal, v, 0.004)
    assert (path[0] == start).all() and (path[-1] == goal).all()
    assert np.abs(np.diff(path, axis=0) / 0.004).max() <= 0.5
    tiny = approach_path(start, np.array([1e-6, 0, 0]), v, 0.004)
    assert len(tiny) == 2  # one period: a set-point never jumps inside a cycle


@pytest.fixture(scope="module")
def paint6():
    from stack.motion.robot import build_robot_model, builtin_robot_yaml, load_robot_description

    desc = load_robot_description(builtin_robot_yaml("paint6"))
    return desc, build_robot_model(desc)


def _like(desc, n=6):
    from stack.motion.trajectory import TrajectoryFile, ValveDelays

    return TrajectoryFile(
        robot=desc.robot_id,
        joint_names=tuple(desc.joint_names),
        control_period_s=0.004,
        time_s=np.array([0.0, 0.004]),
        q=np.zeros((2, n)),
        qd=np.zeros((2, n)),
        valve_open=np.zeros(2, bool),
        valve_events=[],
        cell={"name": "test"},
        planning={},
        valve_delays=ValveDelays(0.06, 0.04),
    )


def test_the_reduced_speed_move_keeps_the_tcp_and_the_joints_slow(paint6):
    desc, model = paint6
    like = _like(desc)
    q0 = np.zeros(6)
    q1 = np.radians([40, -30, 50, 20, 60, -45])
    move = reduced_speed_move(model, desc, q0, q1, 0.004, 250.0, 0.25, like)
    assert (move.q[0] == q0).all() and (move.q[-1] == q1).all()
    assert not move.valve_open.any() and move.valve_events == []
    pts, _ = model.tcp_points_axes(move.q)
    tcp_mm_s = np.linalg.norm(np.diff(pts, axis=0), axis=1) / 0.004 * 1e3
    assert tcp_mm_s.max() <= 250.0
    assert move.planning["max_tcp_speed_mm_s"] == pytest.approx(tcp_mm_s.max(), rel=0.02)
    joint = np.abs(np.diff(move.q, axis=0)) / 0.004
    assert (joint <= 0.25 * desc.velocity_limits + 1e-9).all()
    assert reduced_speed_move(model, desc, q1, q1 + 1e-7, 0.004, 250.0, 0.25, like) is None


def test_the_valve_test_opens_for_its_time_standing_still(paint6):
    desc, _ = paint6
    q = np.radians([0, -10, 20, 0, 50, 0])
    test = valve_test(_like(desc), q, 0.5)
    assert (test.q == q).all() and not test.qd.any()
    assert test.valve_open.sum() * 0.004 == pytest.approx(0.5, abs=0.004)
    assert [e.open for e in test.valve_events] == [True, False]
    assert test.time_s[-1] > test.valve_events[-1].time_s + test.valve_delays.close_s


def test_time_scaling_keeps_the_path_and_scales_valve_events(planned_plate):
    from stack.motion.trajectory import load_trajectory

    traj = load_trajectory(planned_plate)
    half = time_scaled(traj, 0.5, lock_valve=False)
    assert half.duration_s == pytest.approx(2 * traj.duration_s, abs=traj.control_period_s)
    assert abs(half.qd).max() == pytest.approx(0.5 * abs(traj.qd).max(), rel=0.02)
    assert [e.time_s for e in half.valve_events] == pytest.approx(
        [2 * e.time_s for e in traj.valve_events]
    )
    assert (half.q[-1] == traj.q[-1]).all() and (half.q[0] == traj.q[0]).all()
    # the same path: the planned sample k is where the arm is at twice its time
    k = np.arange(len(traj.time_s) - 1)
    assert np.allclose(half.q[2 * k], traj.q[k])
    locked = time_scaled(traj, 0.1, lock_valve=True)
    assert locked.valve_events == [] and not locked.valve_open.any()
    assert len(locked.planning["locked_valve_events"]) == len(traj.valve_events)
    assert math.isclose(locked.duration_s, 10 * traj.duration_s, abs_tol=traj.control_period_s)


def test_valve_command_from_event_pairs():
    from stack.errors import ConfigError
    from stack.motion.trajectory import ValveEvent, valve_command

    t = np.arange(10) * 0.1
    ev = [ValveEvent(0.2, True, 0, 0.25), ValveEvent(0.5, False, 0, 0.55)]
    assert valve_command(t, ev).tolist() == [i in (2, 3, 4) for i in range(10)]
    with pytest.raises(ConfigError, match="^valve event 1: the events must alternate"):
        valve_command(t, ev[:1])
    with pytest.raises(ConfigError, match="^valve event 0: the events must alternate"):
        valve_command(t, ev[::-1])
