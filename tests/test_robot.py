"""Robot descriptions and the Drake cell model (robots/paint6, robots/orbit6)."""

from __future__ import annotations

import json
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
    bad.write_text(
        urdf.read_text().replace(
            '<cylinder radius="0.25" length="0.4"/>', '<mesh filename="package://nopkg/m.stl"/>'
        )
    )
    assert "package://nopkg" in bad.read_text()
    with pytest.raises(ConfigError, match="package 'nopkg' not found .*add its parent folder"):
        load_robot_description(_write_yaml(tmp_path, BASE.format(urdf=bad, joints=_joints())))
    renamed = BASE.format(urdf=urdf, joints=_joints()).replace("joint_6:", "wrist_x:")
    with pytest.raises(ConfigError, match=r"joints.wrist_x: no such movable joint in "
                       r"paint6.urdf — did you mean 'joint_6'\?"):  # fmt: skip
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


def test_flat_or_broken_collision_pieces_are_refused():
    """Drake takes the hull of a piece's points; a piece with no volume, or with a point
    that is not a number, is refused in one line naming it."""
    flat = np.random.default_rng(0).random((40, 3)) * [1.0, 1.0, 0.0] + [2.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match=r"^obstacle piece 0 is flat; give it some thickness"):
        build_robot_model(builtin_robot_yaml("paint6"), obstacles=[flat])
    broken = trimesh.creation.box(extents=[0.1, 0.1, 0.1]).vertices.copy()
    broken[3, 1] = np.nan
    with pytest.raises(ConfigError, match=r"^obstacle piece 0: a point is not a finite number"):
        build_robot_model(builtin_robot_yaml("paint6"), obstacles=[broken])


# ---------------------------------------------------------------- ROS-style URDFs

ROS_ARM = Path(__file__).resolve().parent / "data" / "ros_arm"


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("SPRAYSTACK_CACHE", str(d))
    return d


def _ros_arm_copy(tmp_path: Path) -> Path:
    import shutil

    dst = tmp_path / "ros_arm"
    shutil.copytree(ROS_ARM, dst)
    return dst


def test_ros_urdf_loads_as_the_package_has_it(cache, capfd):
    urdf = (ROS_ARM / "ros_arm_description" / "urdf" / "ros_arm.urdf").read_text()
    for pattern in ("<transmission", '<link name="world"/>', "package://", ".stl"):
        assert pattern in urdf  # the patterns this test is about are really there
    assert 'name="gun"' not in urdf and 'name="tcp"' not in urdf  # robot.yaml adds them
    d = load_robot_description(ROS_ARM / "robot.yaml")
    assert d.model_urdf_path.is_relative_to(cache)
    assert any("14 meshes converted to OBJ" in c for c in d.urdf_changes)
    converted = sorted((cache / "meshes").glob("*.obj"))
    assert len(converted) == 14  # visual and collision meshes of 7 links
    m = build_robot_model(d, workpiece=synthetic_panel_mesh())
    assert m.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    plant = m.plant
    # Drake made the actuators of the transmissions; the model adds none
    names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    assert names == [f"joint{i}_motor" for i in range(1, 7)]
    # continuous joint6 takes its limits from robot.yaml
    assert m.position_upper[5] == pytest.approx(2 * math.pi)
    # the STL collision meshes are collision geometry (link2 to link1 etc. are filtered)
    body = plant.GetBodyByName("link2")
    assert len(plant.GetCollisionGeometriesForBody(body)) == 1
    # the gun of robot.yaml: a collision body on the flange, TCP 30 deg off the flange axis
    gun = plant.GetBodyByName("gun")
    assert len(plant.GetCollisionGeometriesForBody(gun)) == 1
    ctx = m._ctx()
    plant.SetPositions(ctx, m.home)
    flange = plant.GetFrameByName("tool0").CalcPoseInWorld(ctx).rotation().matrix()[:, 2]
    spray = m.fk(m.home).rotation().matrix() @ m.spray_axis
    assert math.degrees(math.acos(flange @ spray)) == pytest.approx(30, abs=1e-6)
    d_flange = plant.GetFrameByName("tool0").CalcPoseInWorld(ctx).translation()
    assert np.linalg.norm(m.fk(m.home).translation() - d_flange) == pytest.approx(
        math.hypot(0.2 * math.sin(math.radians(30)), 0.02 + 0.2 * math.cos(math.radians(30)))
    )
    dist, pair = m.clearance(m.home, max_distance=5.0)
    assert math.isfinite(dist) and pair is not None
    # Drake's warnings (safety_controller, joint friction) are captured, not printed
    assert len(m.parser_warnings) >= 6
    assert "warning" not in capfd.readouterr().err
    from stack.motion.plant import parser_summary

    line = parser_summary(m.parser_warnings, "out/drake_parser.log")
    assert "\n" not in line
    assert line.startswith(f"Drake's URDF parser gave {len(m.parser_warnings)} warnings")
    # prepared once: loading again reuses the cached URDF and meshes
    stamp = d.model_urdf_path.stat().st_mtime_ns
    again = load_robot_description(ROS_ARM / "robot.yaml")
    assert again.model_urdf_path == d.model_urdf_path
    assert again.model_urdf_path.stat().st_mtime_ns == stamp
    assert again.robot_id == d.robot_id


def test_ros_arm_in_the_simulated_cell_uses_drakes_actuators(cache):
    from stack.sim.cell import SimCell
    from stack.sim.options import DrakeSimOptions

    d = load_robot_description(ROS_ARM / "robot.yaml")
    cell = SimCell(d, options=DrakeSimOptions(meshcat=False))
    plant = cell.plant
    assert plant.num_actuators() == 6  # one per joint: the transmissions', none added
    names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    assert names == [f"joint{i}_motor" for i in range(1, 7)]
    assert np.all(np.isfinite(cell.effort_limits)) and cell.effort_limits[0] == 330


def test_missing_joint_limit_names_the_joint(tmp_path, cache):
    arm = _ros_arm_copy(tmp_path)
    urdf = arm / "ros_arm_description" / "urdf" / "ros_arm.urdf"
    text = urdf.read_text()
    text = text.replace('<limit lower="-2.9671" upper="2.9671" effort="150"', '<limit effort="150"')
    urdf.write_text(text)
    with pytest.raises(ConfigError, match=r"joint 'joint3' has no finite position limits; add"):
        build_robot_model(arm / "robot.yaml")
    yaml_text = (arm / "robot.yaml").read_text().replace(", position_deg: [-360, 360]", "")
    (arm / "robot.yaml").write_text(yaml_text)
    with pytest.raises(ConfigError, match=r"joint 'joint3' \(and joint6\).*joints.joint3"):
        build_robot_model(arm / "robot.yaml")


def test_world_joint_to_another_link_is_refused_in_one_line(tmp_path, cache):
    arm = _ros_arm_copy(tmp_path)
    (arm / "robot.yaml").write_text(
        (arm / "robot.yaml").read_text().replace("base_link: base_link", "base_link: link1")
    )
    with pytest.raises(ConfigError, match="welds 'base_link' to the world link; set base_link"):
        load_robot_description(arm / "robot.yaml")


def test_tool_mount_errors(tmp_path, cache):
    arm = _ros_arm_copy(tmp_path)
    text = (arm / "robot.yaml").read_text()
    (arm / "robot.yaml").write_text(text.replace("flange: tool0", "flange: tool9"))
    with pytest.raises(ConfigError, match="tool.flange: no link 'tool9'"):
        load_robot_description(arm / "robot.yaml")
    (arm / "robot.yaml").write_text(text.replace("box: [0.05, 0.05, 0.16]", "box: [0.05, 0.05]"))
    with pytest.raises(ConfigError, match=r"tool.collision.0.box needs 3 sizes"):
        load_robot_description(arm / "robot.yaml")
    (arm / "robot.yaml").write_text(text.replace("link: gun", "link: link6"))
    with pytest.raises(ConfigError, match="already has a link 'link6'"):
        load_robot_description(arm / "robot.yaml")


def test_a_robots_folder_in_the_working_directory_shadows_nothing(tmp_path):
    """docs/robot.md tells users to make robots/myrobot/: the shipped robots and demo cells
    are found by path beside the stack package, never imported by those generic names."""
    import subprocess
    import sys

    for name in ("robots", "sim_configs"):
        (tmp_path / name / "myrobot").mkdir(parents=True)
        (tmp_path / name / "__init__.py").write_text("raise ImportError('the user folder')\n")
    code = (
        "from stack.motion.robot import builtin_robot_yaml; from stack.cli.plan import DEMO_CELL;"
        "print(builtin_robot_yaml('paint6').is_file(), DEMO_CELL.is_file())"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0 and res.stdout.split() == ["True", "True"], res.stderr
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "plan", "--help"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 0 and "cell YAML" in res.stdout, res.stderr


def test_a_drivers_folder_in_the_working_directory_shadows_no_driver(tmp_path):
    """`python -m stack.cli` from a folder holding its own `drivers` package still loads the
    installed fieldbus drivers (the entry points name `drivers.*`)."""
    import subprocess
    import sys

    (tmp_path / "drivers").mkdir()
    (tmp_path / "drivers" / "__init__.py").write_text("raise ImportError('the user folder')\n")
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(
        "hardware:\n  arm: {driver: canopen-402, no_such_key: 1}\n"
        "  valve: {driver: fake}\n  io: {driver: fake}\n"
    )
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "plan", str(cfg), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    # the real driver's options: the unknown key named, with the keys it takes
    assert "hardware.arm: unknown key 'no_such_key' (known: boot_timeout_s, bus," in last, last
    assert "cannot be loaded" not in last and "user folder" not in res.stderr


# -- ROS transmissions with their typical mistakes (issue 21.4) ---------------------------
def _xarm_actuators(folder: Path, transmissions: str):
    """The xArm6-like arm with ``transmissions``: the notes its loading raised, the planner's
    model, and the simulated cell's actuator names."""
    import warnings

    from robots_in_code import xarm6_like

    from stack.motion.urdf import UrdfNote
    from stack.sim.cell import SimCell
    from stack.sim.options import DrakeSimOptions

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d = load_robot_description(xarm6_like(folder, transmissions))
    notes = [str(w.message) for w in caught if issubclass(w.category, UrdfNote)]
    model = build_robot_model(d)
    plant = SimCell(d, options=DrakeSimOptions(meshcat=False)).plant
    names = [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()]
    return notes, model, sorted(names), d


def test_the_public_xarm6_transmission_typo_is_renamed_in_the_copy(tmp_path, cache):
    """The public xArm6 URDF's tran4 names motor3 (tran3's actuator): Drake refuses that
    file; the copy the planner reads renames it, the user's file stays as it is."""
    from robots_in_code import XARM6_TRANSMISSIONS

    assert '<transmission name="tran4">' in XARM6_TRANSMISSIONS
    assert XARM6_TRANSMISSIONS.count('<actuator name="motor3">') == 2
    notes, model, actuators, d = _xarm_actuators(tmp_path, XARM6_TRANSMISSIONS)
    assert notes == [
        "xarm6.urdf: transmission 'tran4' names actuator 'motor3', as 'tran3' does: renamed "
        "'joint4_motor'"
    ]
    assert any("tran4" in c for c in d.urdf_changes)
    assert actuators == ["joint4_motor", "motor1", "motor2", "motor3", "motor5", "motor6"]
    assert model.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    assert d.urdf_path.read_text().count('<actuator name="motor3">') == 2  # not edited
    # Drake's warnings about the mechanical reductions: one short line for all of them
    from stack.motion.plant import parser_summary

    assert len(model.parser_warnings) == 6
    line = parser_summary(model.parser_warnings, "out/drake_parser.log")
    assert "\n" not in line and len(line) < 260, line
    assert line.startswith("Drake's URDF parser gave 6 warnings (first: xarm6.urdf:")
    assert str(cache) not in line  # the user's file is named, not the prepared copy


@pytest.mark.parametrize(
    "fault, note, actuators",
    [
        (
            {5: ("joint5", None)},
            "transmission 'tran5' has no actuator: dropped (the planner needs none)",
            ["joint5_motor", "motor1", "motor2", "motor3", "motor4", "motor6"],
        ),
        (
            {6: ("joint7", "motor6")},
            "transmission 'tran6' drives joint 'joint7', which the URDF does not have: dropped "
            "(the planner needs none)",
            ["joint6_motor", "motor1", "motor2", "motor3", "motor4", "motor5"],
        ),
        (
            {6: (None, "motor6")},
            "transmission 'tran6' names no joint: dropped (the planner needs none)",
            ["joint6_motor", "motor1", "motor2", "motor3", "motor4", "motor5"],
        ),
        (
            {6: ("joint5", "motor6")},
            "transmission 'tran6' drives joint 'joint5' again ('tran5' does): dropped (the "
            "planner needs none)",
            ["joint6_motor", "motor1", "motor2", "motor3", "motor4", "motor5"],
        ),
        (
            {2: ("joint2", "")},
            "transmission 'tran2' names no actuator: renamed 'joint2_motor'",
            ["joint2_motor", "motor1", "motor3", "motor4", "motor5", "motor6"],
        ),
        (
            {3: ("joint3", "motor3", "no type")},
            "transmission 'tran3' has no <type>: dropped (the planner needs none)",
            ["joint3_motor", "motor1", "motor2", "motor4", "motor5", "motor6"],
        ),
        (  # Drake reads no hardware interface: nothing to mend, nothing said
            {k: (f"joint{k}", f"motor{k}", "no interface") for k in range(1, 7)},
            None,
            [f"motor{k}" for k in range(1, 7)],
        ),
    ],
    ids=[
        "no-actuator",
        "unknown-joint",
        "no-joint",
        "joint-twice",
        "unnamed-actuator",
        "no-type",
        "no-hardware-interface",
    ],  # fmt: skip
)
def test_transmission_mistakes_never_stop_a_plan(tmp_path, cache, fault, note, actuators):
    from robots_in_code import transmission

    blocks = []
    for k in range(1, 7):
        joint, act, *how = fault.get(k, (f"joint{k}", f"motor{k}"))
        text = transmission(f"tran{k}", joint, act, interface="no interface" not in how)
        if "no type" in how:
            text = text.replace("<type>transmission_interface/SimpleTransmission</type>", "")
        blocks.append(text)
    notes, model, names, _ = _xarm_actuators(tmp_path, "".join(blocks))
    assert notes == ([f"xarm6.urdf: {note}"] if note else [])
    assert names == actuators  # one per joint: the sim drives a dropped one itself
    assert model.num_joints == 6


def test_an_iiwa_like_arm_takes_its_gun_from_robot_yaml(tmp_path, cache):
    from robots_in_code import iiwa7_like

    d = load_robot_description(iiwa7_like(tmp_path))
    assert d.urdf_changes == ("gun 'gun' mounted on 'lbr_iiwa_link_7'",)
    m = build_robot_model(d, workpiece=synthetic_panel_mesh())
    assert m.num_joints == 7 and m.parser_warnings == ()
    gun = m.plant.GetBodyByName("gun")
    assert len(m.plant.GetCollisionGeometriesForBody(gun)) == 1
    flange = m.plant.GetFrameByName("lbr_iiwa_link_7")
    ctx = m._ctx()
    m.plant.SetPositions(ctx, m.home)
    tcp = m.fk(m.home).translation()
    assert np.linalg.norm(tcp - flange.CalcPoseInWorld(ctx).translation()) == pytest.approx(
        math.hypot(0.15 * math.sin(math.radians(30)), 0.045 + 0.15 * math.cos(math.radians(30)))
    )


def test_parser_warnings_are_one_short_line_each():
    """Drake's inertia warning spans 8 lines (the matrix printed): told in one."""
    from stack.motion.plant import parser_summary, warning_line

    inertia = (
        "/home/u/.cache/spray-stack/urdf/0a1b/arm.urdf:41: warning: While parsing inertia "
        "matrix: MakeFromMomentsAndProductsOfInertia(): The rotational inertia\n"
        "[0.001      0      0]\n[    0  0.001      0]\n[    0      0   0.01]\n"
        "did not pass the test CouldBePhysicallyValid().\n"
        "The associated principal moments of inertia:\n0.001  0.001  0.01\n"
        "do not satisfy the triangle inequality."
    )
    assert warning_line(inertia) == (
        "arm.urdf:41: a link's inertia is not physical (principal moments 0.001 0.001 0.01 do "
        "not satisfy the triangle inequality)"
    )
    friction = "/x/arm.urdf:12: warning: Ignoring friction on joint 'j1'"
    line = parser_summary([inertia, friction, friction], "out/drake_parser.log")
    assert "\n" not in line
    assert line.startswith("Drake's URDF parser gave 3 warnings of 2 kinds (first: arm.urdf:41:")
    assert line.endswith("; all in out/drake_parser.log")


@pytest.mark.parametrize(
    "edit, told",
    [
        (("tcp_frame:", "tcp_fram:"), "unknown key 'tcp_fram' — did you mean 'tcp_frame'?"),
        (
            ("velocity_deg_s: 100, acceleration", "velocity_deg: 100, acceleration"),
            "joints.joint_1: unknown key 'velocity_deg' — did you mean 'velocity_deg_s'?",
        ),
        (
            ("home_deg:", "gun: {tilt: 30}\nhome_deg:"),
            "gun: unknown key 'tilt' — did you mean 'tilt_deg'?",
        ),  # fmt: skip
        (("home_deg:", "colour: red\nhome_deg:"), "unknown key 'colour' (known: base_link,"),
    ],
    ids=["top", "joint", "gun", "not-close"],
)
def test_a_misspelled_robot_yaml_key_is_named_as_typed(tmp_path, edit, told):
    """robot.yaml gets the cell file's treatment: one line, the key as typed, the nearest
    valid one (before the key it stands for is reported missing)."""
    urdf = ROBOTS_DIR / "paint6" / "paint6.urdf"
    text = BASE.format(urdf=urdf, joints=_joints()).replace(*edit, 1)
    with pytest.raises(ConfigError) as err:
        load_robot_description(_write_yaml(tmp_path, text))
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{tmp_path / 'robot.yaml'}: {told}"), line


def test_a_misspelled_tool_key_is_named_as_typed(tmp_path, cache):
    arm = _ros_arm_copy(tmp_path)
    text = (arm / "robot.yaml").read_text()
    for old, new, told in (
        ("  mass_kg: 1.5", "  mass: 1.5", "tool: unknown key 'mass' — did you mean 'mass_kg'?"),
        (
            "rpy_deg: [0, 30, 0]}",
            "rpy: [0, 30, 0]}",
            "tool.pose: unknown key 'rpy' — did you mean 'rpy_deg'?",
        ),  # fmt: skip
        (
            "xyz: [0, 0, 0.09]}",
            "xzy: [0, 0, 0.09]}",
            "tool.collision.0: unknown key 'xzy' — did you mean 'xyz'?",
        ),  # fmt: skip
    ):
        (arm / "robot.yaml").write_text(text.replace(old, new))
        with pytest.raises(ConfigError, match=f"robot.yaml: {told}".replace("?", r"\?")):
            load_robot_description(arm / "robot.yaml")


def test_a_ros_urdf_with_a_duplicated_actuator_name_plans_and_runs_unedited(tmp_path, cache):
    """The xArm6's tran4/motor3 typo as the public file has it: `spraystack run` plans and
    executes the cell on the simulated arm, saying once what the copy changed."""
    from conftest import run_in_process
    from robots_in_code import panel_cell, xarm6_like

    urdf_yaml = xarm6_like(tmp_path)
    before = (urdf_yaml.parent / "xarm6.urdf").read_bytes()
    cfg = panel_cell(tmp_path / "cell", urdf_yaml, "{xyz: [0, -0.45, 0], rpy_deg: [0, 0, 90]}")
    res = run_in_process("run", str(cfg), "--out", str(tmp_path / "run"), "--no-replay", "--json")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["completed"] and r["robot"]["name"] == "xarm6"
    assert r["thickness_um"]["simulated"]["within_tolerance_fraction"] > 0.95
    notes = [ln for ln in res.stderr.splitlines() if ": note: " in ln]
    assert notes == [
        "spraystack run: note: xarm6.urdf: transmission 'tran4' names actuator 'motor3', as "
        "'tran3' does: renamed 'joint4_motor'"
    ]
    assert (urdf_yaml.parent / "xarm6.urdf").read_bytes() == before  # unedited
