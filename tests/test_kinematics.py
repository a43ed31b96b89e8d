"""Drake IK over gun paths: accuracy, reachability report, trust region, collision."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from synthetic import synthetic_raster_path

from stack.motion.kinematics import (
    GunPoseIK,
    IKOptions,
    PoseStatus,
    solve_gun_path,
    swept_clearance,
)
from stack.motion.robot import ROBOTS_DIR, build_robot_model, builtin_robot_yaml
from stack.surface.raster import GunPath


@pytest.fixture(scope="module")
def paint6():
    return build_robot_model(builtin_robot_yaml("paint6"))


@pytest.fixture(scope="module")
def small_path():
    return synthetic_raster_path(size=(0.21, 0.5))


def _single(points, axes) -> GunPath:
    points = np.atleast_2d(points).astype(float)
    axes = np.atleast_2d(axes).astype(float)
    n = len(points)
    return GunPath(
        points=points,
        axes=axes,
        stroke_id=np.zeros(n, int),
        valve_on=np.ones(n, bool),
        speed_m_s=np.full(n, 0.25),
    )


def test_fk_of_solution_matches_targets(paint6, small_path):
    opt = IKOptions(min_distance_m=None)
    jp = solve_gun_path(paint6, small_path, opt)
    assert jp.q.shape == (len(small_path.points), 6)
    assert jp.success.all() and jp.report.success_fraction == 1.0
    pts, axes = paint6.tcp_points_axes(jp.q)
    err = np.linalg.norm(pts - small_path.points, axis=1)
    assert err.max() <= opt.position_tol_m * math.sqrt(3) * 1.01
    ang = np.degrees(np.arccos(np.clip(np.sum(axes * small_path.axes, axis=1), -1, 1)))
    assert ang.max() <= opt.angle_tol_deg * 1.01
    assert np.allclose(jp.position_error_m, err, atol=1e-9)
    assert np.all((jp.q >= paint6.position_lower) & (jp.q <= paint6.position_upper))


def test_trust_region_keeps_configuration_inside_strokes(paint6, small_path):
    opt = IKOptions(min_distance_m=None)
    jp = solve_gun_path(paint6, small_path, opt)
    sid = small_path.stroke_id
    same = (sid[1:] == sid[:-1]) & (sid[1:] >= 0)
    dq = np.abs(np.diff(jp.q, axis=0))[same]
    assert dq.max() <= opt.trust_region_rad + 1e-6
    assert dq.max() < 0.1  # 10 mm steps move the joints only a little
    assert jp.report.configuration_change_strokes == ()


def test_trust_region_holds_a_flipped_seed(paint6):
    """A pose solved from a flipped-wrist seed stays in the seed's branch."""
    ik = GunPoseIK(paint6, IKOptions(min_distance_m=None))
    ik.set_target([0.9, 0.2, 0.7], [0, 0, -1.0])
    a = ik.solve(paint6.home, None)
    assert a.ok
    flipped = a.q + np.array([0, 0, 0, math.pi, 0, math.pi])
    flipped[4] = -a.q[4]
    flipped = np.clip(flipped, ik.lower, ik.upper)
    b = ik.solve(flipped, 0.15)
    assert b.ok  # the flipped wrist reaches the same pose ...
    assert np.abs(b.q - flipped).max() <= 0.15 + 1e-6  # ... and the solver stays there
    assert np.abs(b.q - a.q).max() > 1.0


def test_unreachable_pose_is_reported_not_dropped(paint6):
    pts = np.array([[0.9, 0.0, 0.7], [0.91, 0.0, 0.7], [3.5, 0.0, 0.7], [0.92, 0.0, 0.7]])
    jp = solve_gun_path(paint6, _single(pts, [[0, 0, -1.0]] * 4), IKOptions(min_distance_m=None))
    assert list(jp.success) == [True, True, False, True]
    assert jp.q.shape == (4, 6)
    (issue,) = jp.report.issues
    assert issue.index == 2 and issue.stroke == 0
    assert issue.status in (PoseStatus.POSITION, PoseStatus.JOINT_LIMIT)
    assert issue.position_error_m > 1.0
    assert jp.report.failed_strokes == (0,)
    assert "1 poses" not in jp.report.summary() and "3/4" in jp.report.summary()
    json.dumps(jp.report.to_dict())


def test_joint_limit_reason(tmp_path):
    text = (ROBOTS_DIR / "paint6" / "robot.yaml").read_text()
    text = text.replace("urdf: paint6.urdf", f"urdf: {ROBOTS_DIR / 'paint6' / 'paint6.urdf'}")
    text = text.replace(
        "joint_1: {velocity_deg_s: 150,", "joint_1: {position_deg: [-10, 10], velocity_deg_s: 150,"
    )
    (tmp_path / "robot.yaml").write_text(text)
    m = build_robot_model(tmp_path / "robot.yaml")
    jp = solve_gun_path(
        m, _single([[0.1, 1.2, 0.7]], [[0, 0, -1.0]]), IKOptions(min_distance_m=None, restarts=1)
    )
    (issue,) = jp.report.issues
    assert issue.status == PoseStatus.JOINT_LIMIT
    assert "joint_1" in issue.limit_joints


def test_configuration_change_is_flagged(paint6):
    pts = np.column_stack([np.full(5, 0.9), np.linspace(0, 0.04, 5), np.full(5, 0.7)])
    opt = IKOptions(
        min_distance_m=None,
        trust_region_rad=1e-5,
        config_change_rad=1e-4,
        repair_strokes=False,
        restarts=0,
    )
    jp = solve_gun_path(paint6, _single(pts, [[0, 0, -1.0]] * 5), opt)
    assert jp.status[0] == PoseStatus.OK
    assert all(s == PoseStatus.CONFIG_CHANGE for s in jp.status[1:])
    assert jp.report.configuration_change_strokes == (0,)
    assert not jp.success[1:].any()


def test_collision_constraint_moves_the_arm_away(paint6):
    gp = _single([[0.9, 0.3, 0.7]], [[0, 0, -1.0]])
    free = solve_gun_path(paint6, gp, IKOptions(min_distance_m=None, angle_tol_deg=2.0))
    ctx = paint6._ctx()
    paint6.plant.SetPositions(ctx, free.q[0])
    wrist = paint6.plant.GetFrameByName("link_5").CalcPoseInWorld(ctx).translation()
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    box.apply_translation(wrist)
    m = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[box])
    assert m.clearance(free.q[0])[0] < 0  # the unconstrained solution collides
    jp = solve_gun_path(m, gp, IKOptions(min_distance_m=0.02, angle_tol_deg=2.0))
    assert jp.success[0]
    assert m.clearance(jp.q[0])[0] >= 0.02 - 1e-3
    assert jp.clearance_m[0] >= 0.02 - 1e-3


def test_unavoidable_collision_is_reported(paint6):
    tcp = np.array([0.9, 0.3, 0.7])
    box = trimesh.creation.box(extents=[0.6, 0.6, 0.6])
    box.apply_translation(tcp + [0, 0, 0.45])  # engulfs everything behind the nozzle
    m = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[box])
    jp = solve_gun_path(m, _single([tcp], [[0, 0, -1.0]]), IKOptions(restarts=1))
    (issue,) = jp.report.issues
    assert issue.status == PoseStatus.COLLISION
    assert issue.clearance_m < 0.02 and "closest pair" in issue.detail


def test_swept_clearance_finds_a_collision_between_free_poses(paint6):
    """Both ends clear of a box, the straight joint move between them sweeps the gun through it."""
    q_a = paint6.home.copy()
    q_b = q_a.copy()
    q_b[0] += 0.6
    q_mid = (q_a + q_b) / 2
    box = trimesh.creation.box(extents=[0.12, 0.12, 0.12])
    box.apply_translation(paint6.fk(q_mid).translation())
    m = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[box])
    assert m.clearance(q_a)[0] > 0.05 and m.clearance(q_b)[0] > 0.05
    c = swept_clearance(m, np.array([0.0, 1.0]), np.vstack([q_a, q_b]))
    assert c.min_clearance_m < 0 and "obstacle" in c.pair
    assert 0.3 < c.time_s < 0.7
    # the same minimum as a query at each of the 301 configurations 0.002 rad apart (and
    # where), with far fewer queries: the clearance bounds the next ones
    f = np.linspace(0.0, 1.0, 301)
    every = [m.clearance(q_a + x * (q_b - q_a))[0] for x in f]
    assert c.min_clearance_m == pytest.approx(min(every), abs=1e-9)
    assert c.time_s == pytest.approx(f[int(np.argmin(every))], abs=1e-9)
    assert c.checked_configurations < 301
    free = swept_clearance(paint6, np.array([0.0, 1.0]), np.vstack([q_a, q_b]))
    assert free.min_clearance_m > 0.05


def test_swept_clearance_misses_no_contact_between_its_queries(paint6):
    """A thin plate just under the gun's path halfway along a long move: the walk skips
    queries where the clearance is large, never over the plate."""
    q_a = paint6.home.copy()
    q_b = q_a.copy()
    q_b[0] += 1.0
    X = paint6.fk((q_a + q_b) / 2)
    plate = trimesh.creation.box(extents=[0.02, 0.02, 0.004])
    plate.apply_translation(X.translation() + np.array([0.0, 0.0, -0.005]))
    m = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[plate])
    c = swept_clearance(m, np.array([0.0, 2.0]), np.vstack([q_a, q_b]), required_m=0.0)
    f = np.linspace(0.0, 1.0, 501)
    every = min(m.clearance(q_a + x * (q_b - q_a))[0] for x in f)
    assert c.min_clearance_m == pytest.approx(every, abs=1e-9)


def test_second_robot_solves_a_raster():
    m = build_robot_model(builtin_robot_yaml("orbit6"))
    gp = synthetic_raster_path(center=(0.55, 0.0, 0.1), size=(0.21, 0.4))
    jp = solve_gun_path(m, gp, IKOptions(min_distance_m=None))
    assert jp.report.success_fraction == 1.0
    pts, axes = m.tcp_points_axes(jp.q)
    assert np.linalg.norm(pts - gp.points, axis=1).max() < 4e-4
    assert np.min(np.sum(axes * gp.axes, axis=1)) > math.cos(math.radians(2.05))


# ------------------------------------------------------------------ one IK pass (issue 22)
def test_newton_continuation_lands_on_the_target_like_snopt(paint6, small_path):
    """The Gauss-Newton steps put the TCP on the point and the spray axis on the target
    axis (to 1e-5); the solutions stay within a hair of SNOPT's along the strokes."""
    newton = solve_gun_path(paint6, small_path, IKOptions(min_distance_m=None))
    snopt = solve_gun_path(
        paint6, small_path, IKOptions(min_distance_m=None, newton_continuation=False)
    )
    assert newton.success.all() and snopt.success.all()
    assert newton.report.solver_calls < 0.05 * snopt.report.solver_calls
    stroke = np.asarray(small_path.stroke_id) >= 0
    assert newton.position_error_m[stroke][1:].max() < 1e-5
    assert np.degrees(newton.angle_error_rad[stroke][1:]).max() < 1e-3
    assert np.abs(newton.q[stroke] - snopt.q[stroke]).max() < 0.02


def test_strokes_are_solved_once_for_every_tour_order(paint6, small_path):
    """solve_strokes solves each stroke once; solve_tour reuses the solutions (backwards for
    a reversed stroke) and solves only the air moves of that order."""
    from stack.motion.kinematics import solve_strokes, solve_tour
    from stack.ttoi.graph import Tour, Visit
    from stack.ttoi.gunpath import gun_path

    strokes = small_path.strokes
    opt = IKOptions(min_distance_m=None)
    solved = solve_strokes(paint6, strokes, [(0, False), (1, True), (2, False)], opt)
    assert solved.report.success_fraction == 1.0
    ends = solved.end_configs()
    assert ends.shape == (2 * len(strokes), 6)
    for visits in ([(0, False), (1, True), (2, False)], [(2, True), (0, True), (1, False)]):
        tour = Tour(tuple(Visit(k, r) for k, r in visits), 0.0, 0.0)
        path = gun_path(strokes, tour, retract=0.03, step=0.01, home=paint6.fk(paint6.home)
                        .translation())  # fmt: skip
        jp = solve_tour(paint6, path, solved, opt, seed_q=paint6.home)
        assert jp.success.all()
        sid = np.asarray(path.stroke_id)
        for k, rev in visits:
            q = solved.solutions[k].q
            np.testing.assert_array_equal(jp.q[sid == k], q[::-1] if rev else q)
        air = sid < 0
        assert 0 < jp.report.solver_calls <= 3 * air.sum()  # only the air moves are solved
        # each air move leaves the last stroke pose and reaches the next without a jump
        assert np.abs(np.diff(jp.q, axis=0)).max() < 0.2


def test_a_stroke_can_be_solved_again_with_the_gun_rolled(paint6, small_path):
    from stack.motion.kinematics import solve_strokes, stroke_alternatives

    stroke = small_path.strokes[0]
    opt = IKOptions(min_distance_m=None, replan_roll_deg=(-60.0, 60.0))
    solved = solve_strokes(paint6, [stroke], [(0, False)], opt)
    alternatives = dict(stroke_alternatives(paint6, stroke, solved.solutions[0], opt))
    assert {"roll -60 deg", "roll +60 deg"} <= set(alternatives)
    for alt in alternatives.values():
        pts, axes = paint6.tcp_points_axes(alt.q)
        assert np.abs(pts - stroke.points).max() < 1e-3
        assert np.degrees(np.arccos(np.clip((axes * stroke.axes).sum(1), -1, 1))).max() < 1.0
        assert np.abs(alt.q - solved.solutions[0].q).max() > 0.3  # another configuration
