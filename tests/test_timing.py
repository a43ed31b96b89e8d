"""TOPP-RA timing: limits at the control period, cruise speed, infeasible speed, valve events."""

from __future__ import annotations

import re

import numpy as np
import pytest

from stack.errors import PlanningError
from stack.kinematics import IKOptions, solve_gun_path, synthetic_raster_path
from stack.robot import ROBOTS_DIR, build_robot_model, builtin_robot_yaml
from stack.timing import TimingOptions, time_joint_path

V = 0.2563


@pytest.fixture(scope="module")
def paint6():
    return build_robot_model(builtin_robot_yaml("paint6"))


@pytest.fixture(scope="module")
def planned(paint6):
    gp = synthetic_raster_path(size=(0.21, 0.5), speed_m_s=V)
    jp = solve_gun_path(paint6, gp, IKOptions(min_distance_m=None))
    assert jp.success.all()
    return gp, jp, time_joint_path(paint6, gp, jp)


def test_limits_hold_at_control_period(paint6, planned):
    _, _, tt = planned
    dt = tt.control_period_s
    assert dt == 0.004 and np.allclose(np.diff(tt.time_s), dt)
    assert np.all(np.abs(tt.qd) <= paint6.velocity_limits * (1 + 1e-9))
    assert np.all(np.abs(tt.qdd) <= paint6.acceleration_limits * (1 + 1e-9))
    assert np.all(tt.q >= paint6.position_lower) and np.all(tt.q <= paint6.position_upper)
    assert tt.report.joint_limits_ok
    # velocities are consistent with positions (trapezoid rule), accelerations with velocities
    dq = np.diff(tt.q, axis=0)
    assert np.abs(dq - 0.5 * dt * (tt.qd[1:] + tt.qd[:-1])).max() < 1e-4
    fd_acc = np.diff(tt.qd, axis=0) / dt
    assert np.all(np.abs(fd_acc) <= paint6.acceleration_limits * 1.01)
    # at rest at both ends
    assert np.allclose(tt.qd[0], 0) and np.allclose(tt.qd[-1], 0)


def test_cruise_speed_within_2_percent(paint6, planned):
    gp, _, tt = planned
    r = tt.report
    assert r.speed_issues == () and r.tool_speed_within_2pct_fraction == 1.0
    v = tt.tcp_speed_m_s[tt.painted]
    assert r.painted_samples > 100 and np.all(np.abs(v / V - 1) <= 0.02)
    # independent check: finite differences of FK positions along painted samples
    p = tt.tcp_position_m
    both = tt.painted[1:] & tt.painted[:-1]
    fd = np.linalg.norm(np.diff(p, axis=0), axis=1)[both] / tt.control_period_s
    assert np.all(np.abs(fd / V - 1) <= 0.02)
    # accelerates only in the lead-in: each stroke starts at rest and is at speed at the edge
    for st in [s for s in tt.segments if s.kind == "stroke"]:
        m = tt.stroke_id == st.stroke
        assert tt.tcp_speed_m_s[np.nonzero(m)[0][0]] < 0.25 * V
        first_painted = np.nonzero(m & tt.painted)[0][0]
        assert tt.tcp_speed_m_s[first_painted] >= 0.98 * V
    # TCP runs on the 3.1 m offset sphere: painted length 0.5 m * 3.1 / 3 per stroke
    assert r.spray_time_s == pytest.approx(3 * 0.5 * 3.1 / 3.0 / V, rel=0.01)
    assert r.path_length_m["spray"] > 3 * 0.6


def test_valve_events_lead_the_paint_edge(paint6, planned):
    _, _, tt = planned
    od = paint6.description.gun.valve_open_delay_s
    cd = paint6.description.gun.valve_close_delay_s
    ev = tt.valve_events
    assert len(ev) == 6 and [e.open for e in ev] == [True, False] * 3
    for e in ev:
        delay = od if e.open else cd
        assert e.time_s == pytest.approx(e.paint_edge_time_s - delay, abs=1e-9)
    # the gun reaches the paint edge when the painted samples begin
    for e in ev[0::2]:
        k = int(np.searchsorted(tt.time_s, e.paint_edge_time_s))
        assert tt.painted[k] and not tt.painted[k - 2]
    # sampled valve state follows the commands
    k_open = int(np.ceil(ev[0].time_s / tt.control_period_s))
    assert tt.valve_open[k_open] and not tt.valve_open[k_open - 1]
    assert tt.valve_open.sum() == pytest.approx(tt.painted.sum(), rel=0.05)


def test_custom_valve_delays(paint6, planned):
    gp, jp, _ = planned
    tt = time_joint_path(
        paint6, gp, jp, TimingOptions(valve_open_delay_s=0.2, valve_close_delay_s=0.0)
    )
    e0, e1 = tt.valve_events[:2]
    assert e0.paint_edge_time_s - e0.time_s == pytest.approx(0.2)
    assert e1.paint_edge_time_s == pytest.approx(e1.time_s)


def test_unreachable_speed_reported_with_reachable_speed(paint6):
    gp = synthetic_raster_path(size=(0.07, 0.5), speed_m_s=2.0)  # 2 m/s after a 60 mm lead-in
    jp = solve_gun_path(paint6, gp, IKOptions(min_distance_m=None))
    tt = time_joint_path(paint6, gp, jp)
    (issue,) = tt.report.speed_issues
    assert issue.stroke == 0 and issue.target_speed_m_s == pytest.approx(2.0)
    assert 0.0 < issue.reachable_speed_m_s < 2.0 and issue.shortfall_fraction > 0.02
    assert 0.0 <= issue.arc_position_m <= 0.5 and issue.retimed
    assert "acceleration" in issue.limiting
    # the stroke was re-timed and now cruises at the reachable speed
    v = tt.tcp_speed_m_s[tt.painted]
    assert np.all(np.abs(v / issue.reachable_speed_m_s - 1) <= 0.02)
    assert tt.report.tool_speed_within_2pct_fraction == 0.0
    assert tt.report.joint_limits_ok
    with pytest.raises(PlanningError, match="reachable"):
        time_joint_path(paint6, gp, jp, TimingOptions(on_unreachable_speed="raise"))


def test_velocity_limited_speed(tmp_path):
    text = (ROBOTS_DIR / "paint6" / "robot.yaml").read_text()
    text = text.replace("urdf: paint6.urdf", f"urdf: {ROBOTS_DIR / 'paint6' / 'paint6.urdf'}")
    text = re.sub(r"velocity_deg_s: \d+", "velocity_deg_s: 5", text)  # a very slow arm
    (tmp_path / "robot.yaml").write_text(text)
    m = build_robot_model(tmp_path / "robot.yaml")
    assert m.velocity_limits[0] == pytest.approx(np.radians(5))
    gp = synthetic_raster_path(size=(0.07, 0.5), speed_m_s=V, lead_m=0.1)
    jp = solve_gun_path(m, gp, IKOptions(min_distance_m=None))
    tt = time_joint_path(m, gp, jp)
    (issue,) = tt.report.speed_issues
    assert "velocity limit of joint_" in issue.limiting
    assert issue.reachable_speed_m_s < V


def test_failed_poses_need_explicit_skip(paint6, planned):
    gp, jp, _ = planned
    import copy

    bad = copy.copy(jp)
    bad.success = jp.success.copy()
    bad.success[5] = False
    with pytest.raises(PlanningError, match="no IK solution"):
        time_joint_path(paint6, gp, bad)
    tt = time_joint_path(paint6, gp, bad, TimingOptions(allow_failed_poses=True))
    assert tt.report.skipped_poses == (5,)


@pytest.mark.slow
def test_hood_sized_program_end_to_end(paint6, tmp_path):
    from stack.kinematics import synthetic_panel_mesh
    from stack.trajectory import from_timed, load_trajectory, write_trajectory

    m = build_robot_model(builtin_robot_yaml("paint6"), workpiece=synthetic_panel_mesh())
    gp = synthetic_raster_path()
    jp = solve_gun_path(m, gp, IKOptions())
    assert jp.report.success_fraction >= 0.99 and jp.report.min_clearance_m >= 0.02
    tt = time_joint_path(m, gp, jp)
    assert tt.report.joint_limits_ok and tt.report.tool_speed_within_2pct_fraction >= 0.99
    write_trajectory(tmp_path, from_timed(tt, m.robot_id, {"name": "synthetic"}))
    assert len(load_trajectory(tmp_path, robot=m).time_s) == tt.report.samples
