"""Robot descriptions and the Drake cell model (robots/paint6, robots/orbit6)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from synthetic import synthetic_panel_mesh

from stack.errors import ConfigError
from stack.motion.robot import (
    ROBOTS_DIR,
    build_robot_model,
    builtin_robot_yaml,
    load_robot_description,
    tile_workpiece,
)


@pytest.fixture(scope="module")
def paint6():
    return build_robot_model(builtin_robot_yaml("paint6"))


def test_paint6_description_in_si():
    d = load_robot_description(builtin_robot_yaml("paint6"))
    assert d.name == "paint6" and d.tcp_frame == "tcp"
    assert d.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    assert d.velocity_limits[0] == pytest.approx(math.radians(150))
    assert d.acceleration_limits[5] == pytest.approx(math.radians(1600))
    assert d.home[4] == pytest.approx(math.radians(45))
    assert d.gun.tilt_deg == 45 and d.gun.valve_open_delay_s == pytest.approx(0.06)
    assert len(d.urdf_sha256) == 64


def test_paint6_geometry(paint6):
    m = paint6
    assert m.num_joints == 6
    rng = np.random.default_rng(1)
    ctx = m._ctx()
    plant = m.plant
    reach = []
    for _ in range(200):
        q = rng.uniform(m.position_lower, m.position_upper)
        plant.SetPositions(ctx, q)
        X6 = plant.GetFrameByName("link_6").CalcPoseInWorld(ctx)
        axis6 = X6.rotation().matrix()[:, 0]  # joint 6 axis
        spray = m.fk(q).rotation().matrix() @ m.spray_axis
        # the gun is tilted 45 deg from the flange axis at every configuration
        assert math.degrees(math.acos(np.clip(axis6 @ spray, -1, 1))) == pytest.approx(45, abs=0.01)
        sh = plant.GetFrameByName("link_2").CalcPoseInWorld(ctx).translation()
        wc = plant.GetFrameByName("link_5").CalcPoseInWorld(ctx).translation()
        reach.append(np.linalg.norm(wc - sh))
    # shoulder to wrist centre: up to 0.85 + hypot(0.95, 0.12) = 1.8075 m (+0.15 m offset)
    assert 1.5 < max(reach) <= 1.8076


def test_base_pose_moves_the_robot(paint6):
    m2 = build_robot_model(
        builtin_robot_yaml("paint6"), base_pose={"xyz": [1.0, 2.0, 0.5], "rpy_deg": [0, 0, 90]}
    )
    p0 = paint6.fk(paint6.home).translation()
    p1 = m2.fk(m2.home).translation()
    assert p1 == pytest.approx([1.0 - p0[1], 2.0 + p0[0], 0.5 + p0[2]], abs=1e-9)


def test_second_robot_through_yaml():
    m = build_robot_model(builtin_robot_yaml("orbit6"))
    assert m.joint_names[0] == "shoulder_pan" and m.description.tcp_frame == "nozzle"
    assert m.spray_axis == pytest.approx([1, 0, 0])
    assert m.position_lower[2] == pytest.approx(math.radians(-165))  # YAML narrows the URDF
    ctx = m._ctx()
    m.plant.SetPositions(ctx, m.home)
    flange = m.plant.GetFrameByName("tool0").CalcPoseInWorld(ctx).rotation().matrix()[:, 1]
    spray = m.fk(m.home).rotation().matrix() @ m.spray_axis
    assert math.degrees(math.acos(flange @ spray)) == pytest.approx(30, abs=0.01)
    assert m.robot_id.name == "orbit6"


def test_no_remote_packages_anywhere():
    for f in ROBOTS_DIR.rglob("*"):
        if f.is_file() and f.suffix in (".urdf", ".sdf", ".yaml", ".xml"):
            assert "package://" not in f.read_text(), f


def _write_yaml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    return p


BASE = """
name: p
urdf: {urdf}
base_link: base_link
tcp_frame: tcp
joints:
{joints}
home_deg: [0, 0, 0, 0, 45, 0]
"""


def _joints(skip=None, extra=""):
    rows = []
    for i in range(1, 7):
        if i == skip:
            continue
        rows.append(f"  joint_{i}: {{velocity_deg_s: 100, acceleration_deg_s2: 300{extra}}}")
    return "\n".join(rows)


def test_yaml_errors_are_clear(tmp_path):
    urdf = ROBOTS_DIR / "paint6" / "paint6.urdf"
    with pytest.raises(ConfigError, match="missing key 'tcp_frame'"):
        load_robot_description(_write_yaml(tmp_path, "name: x\nurdf: a\n"))
    with pytest.raises(ConfigError, match="not found"):
        load_robot_description(
            _write_yaml(tmp_path, BASE.format(urdf="nope.urdf", joints=_joints()))
        )
    with pytest.raises(ConfigError, match="home_deg must list 5"):
        load_robot_description(_write_yaml(tmp_path, BASE.format(urdf=urdf, joints=_joints(6))))
    with pytest.raises(ConfigError, match="velocity_deg_s must be > 0"):
        load_robot_description(
            _write_yaml(
                tmp_path,
                BASE.format(urdf=urdf, joints=_joints()).replace(
                    "velocity_deg_s: 100", "velocity_deg_s: -1", 1
                ),
            )
        )
    bad = tmp_path / "pkg.urdf"
    bad.write_text(urdf.read_text().replace("<robot name", "<!-- package://x --><robot name"))
    with pytest.raises(ConfigError, match="package://"):
        load_robot_description(_write_yaml(tmp_path, BASE.format(urdf=bad, joints=_joints())))
    renamed = BASE.format(urdf=urdf, joints=_joints()).replace("joint_6:", "wrist_x:")
    with pytest.raises(ConfigError, match="do not match"):
        build_robot_model(_write_yaml(tmp_path, renamed))
    outside = BASE.format(urdf=urdf, joints=_joints()).replace(
        "[0, 0, 0, 0, 45, 0]", "[0, 0, 0, 0, 170, 0]"
    )
    with pytest.raises(ConfigError, match="outside the joint position limits"):
        build_robot_model(_write_yaml(tmp_path, outside))


def test_workpiece_tiles_cover_the_surface():
    mesh = synthetic_panel_mesh()
    pieces = tile_workpiece(mesh, tile_m=0.2)
    assert 20 <= len(pieces) <= 80
    hulls = [trimesh.convex.convex_hull(p) for p in pieces]
    # every surface vertex lies in (or on) some convex piece
    probe = mesh.vertices[::7]
    inside = np.zeros(len(probe), bool)
    for h in hulls:
        inside |= trimesh.proximity.signed_distance(h, probe) > -1e-6
    assert inside.all()
    # pieces stay close to the surface: thickness 5 mm + tile sagitta (~2 mm)
    for pts in pieces:
        c = pts - pts.mean(axis=0)
        normal = np.linalg.svd(c, full_matrices=False)[2][-1]
        assert np.ptp(c @ normal) < 0.009


def test_clearance_sees_workpiece_and_obstacles(paint6):
    m = build_robot_model(builtin_robot_yaml("paint6"), workpiece=synthetic_panel_mesh())
    assert m.workpiece_geometry > 0
    d, pair = m.clearance(m.home, max_distance=2.0)
    assert 0.05 < d < 1.0 and "workpiece" in pair
    tcp = paint6.fk(paint6.home).translation()
    box = trimesh.creation.box(extents=[0.3, 0.3, 0.3])
    box.apply_translation(tcp)
    m2 = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[box])
    d2, pair2 = m2.clearance(m2.home)
    assert d2 < 0 and set(pair2) == {"gun_link", "obstacle"}
