"""Robots made in code for the tests: URDFs shaped like public ones, with their faults.

* :func:`xarm6_like` — a 6-axis 0.7 m arm with the joint frames, limits and efforts of the
  public xArm6 description, written the way its ROS package writes it (a ``<transmission>``
  per joint with a ``hardwareInterface`` and a ``mechanicalReduction``) and with its typo:
  ``tran4`` names its actuator ``motor3``, which ``tran3`` already drives.
* :func:`iiwa7_like` — a 7-axis 0.8 m arm with the frames, limits and masses of pybullet's
  ``kuka_iiwa/model.urdf`` (no transmissions, no gun: the gun comes from robot.yaml's
  ``tool:``).

Both are our own text (boxes and cylinders as geometry, not the vendors' meshes); only the
kinematic layout follows the public files. ``transmissions`` lets a test write any fault a
ROS transmission block carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

PI = math.pi


@dataclass(frozen=True)
class Link:
    name: str
    mass_kg: float
    inertia: float  # kg m² on each axis
    shape: str  # URDF geometry element, in the link frame
    origin: str = "0 0 0"


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    xyz: str
    rpy: str
    lower: float
    upper: float
    effort: float
    velocity: float


def transmission(name: str, joint: str | None, actuator: str | None, interface=True) -> str:
    """A ROS ``<transmission>`` block; ``None`` leaves the joint or actuator element out."""
    hw = (
        "<hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface>"
        if interface
        else ""
    )
    kind = "<type>transmission_interface/SimpleTransmission</type>"
    parts = [f'<transmission name="{name}">', kind]
    if joint is not None:
        parts.append(f'<joint name="{joint}">{hw}</joint>')
    if actuator is not None:
        parts.append(
            f'<actuator name="{actuator}">{hw}<mechanicalReduction>100</mechanicalReduction>'
            "</actuator>"
        )
    parts.append("</transmission>")
    return "".join(parts)


def urdf_text(name: str, links: list[Link], joints: list[Joint], extra: str = "") -> str:
    out = [f'<?xml version="1.0"?>\n<robot name="{name}">']
    for ln in links:
        i = f"{ln.inertia:g}"
        out.append(
            f'  <link name="{ln.name}">\n'
            f'    <inertial><origin xyz="{ln.origin}"/><mass value="{ln.mass_kg:g}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
            f'    <visual><origin xyz="{ln.origin}"/><geometry>{ln.shape}</geometry></visual>\n'
            f'    <collision><origin xyz="{ln.origin}"/><geometry>{ln.shape}</geometry>'
            "</collision>\n  </link>"
        )
    for j in joints:
        out.append(
            f'  <joint name="{j.name}" type="revolute">\n'
            f'    <parent link="{j.parent}"/><child link="{j.child}"/>\n'
            f'    <origin xyz="{j.xyz}" rpy="{j.rpy}"/><axis xyz="0 0 1"/>\n'
            f'    <limit lower="{j.lower:.5f}" upper="{j.upper:.5f}" effort="{j.effort:g}" '
            f'velocity="{j.velocity:g}"/>\n  </joint>'
        )
    out.append(extra)
    out.append("</robot>\n")
    return "\n".join(out)


def _cyl(r: float, length: float) -> str:
    return f'<cylinder radius="{r:g}" length="{length:g}"/>'


# -- xArm6-like --------------------------------------------------------------------------
XARM6_JOINTS = [
    Joint("joint1", "link_base", "link1", "0 0 0.267", "0 0 0", -2 * PI, 2 * PI, 50, 3.14),
    Joint("joint2", "link1", "link2", "0 0 0", f"{-PI / 2} 0 0", -2.059, 2.0944, 50, 3.14),
    Joint("joint3", "link2", "link3", "0.0535 -0.2845 0", "0 0 0", -3.927, 0.19198, 32, 3.14),
    Joint(
        "joint4", "link3", "link4", "0.0775 0.3425 0", f"{-PI / 2} 0 0", -2 * PI, 2 * PI, 32, 3.14
    ),  # fmt: skip
    Joint("joint5", "link4", "link5", "0 0 0", f"{PI / 2} 0 0", -1.69297, PI, 32, 3.14),
    Joint(
        "joint6", "link5", "link6", "0.076 0.097 0", f"{-PI / 2} 0 0", -2 * PI, 2 * PI, 20, 3.14
    ),  # fmt: skip
]
XARM6_LINKS = [
    Link("link_base", 2.7, 0.005, _cyl(0.06, 0.16), "0 0 0.08"),
    Link("link1", 2.2, 0.01, _cyl(0.05, 0.12), "0 0 -0.03"),
    Link("link2", 1.7, 0.01, '<box size="0.07 0.26 0.07"/>', "0.02 -0.14 0"),
    Link("link3", 1.4, 0.005, _cyl(0.045, 0.10), "0.04 0.04 0"),
    Link("link4", 1.1, 0.005, _cyl(0.04, 0.20), "0 0 -0.10"),
    Link("link5", 1.2, 0.003, _cyl(0.04, 0.08), "0.04 0.04 0"),
    Link("link6", 0.17, 0.0002, _cyl(0.035, 0.02), "0 0 -0.01"),
]
#: the public file's transmission block: tran4 names motor3 (tran3's actuator) again
XARM6_TRANSMISSIONS = "".join(
    transmission(f"tran{k}", f"joint{k}", f"motor{3 if k == 4 else k}") for k in range(1, 7)
)


def xarm6_like(folder: Path, transmissions: str = XARM6_TRANSMISSIONS) -> Path:
    """``folder/xarm6/robot.yaml`` and its URDF (gun via ``tool:`` on ``link6``)."""
    d = Path(folder) / "xarm6"
    d.mkdir(parents=True, exist_ok=True)
    (d / "xarm6.urdf").write_text(urdf_text("xarm6", XARM6_LINKS, XARM6_JOINTS, transmissions))
    joints = "\n".join(
        f"  {j.name}: {{velocity_deg_s: 180, acceleration_deg_s2: 600}}" for j in XARM6_JOINTS
    )
    (d / "robot.yaml").write_text(
        "# xArm6-like test arm (tests/robots_in_code.py): its URDF as the ROS package has it\n"
        "name: xarm6\nurdf: xarm6.urdf\nbase_link: link_base\ntcp_frame: tcp\n"
        f"spray_axis: [0, 0, 1]\njoints:\n{joints}\n"
        "home_deg: [0, -30, -60, 0, 90, 0]\n"
        "tool:\n  flange: link6\n  link: gun\n"
        "  pose: {xyz: [0, 0, 0.03], rpy_deg: [0, 30, 0]}\n"
        "  tcp: {xyz: [0, 0, 0.12], rpy_deg: [0, 0, 0]}\n"
        "  mass_kg: 0.5\n"
        "  collision:\n    - {box: [0.04, 0.04, 0.09], xyz: [0, 0, 0.05]}\n"
        "self_collision:\n  - [gun, link_base]\n  - [gun, link1]\n  - [gun, link2]\n"
        "gun:\n  name: compact automatic gun, 30 deg head\n  tilt_deg: 30\n  standoff_m: 0.10\n"
        "  valve_open_delay_s: 0.04\n  valve_close_delay_s: 0.03\n"
    )
    return d / "robot.yaml"


# -- KUKA iiwa 7-like --------------------------------------------------------------------
_L = "lbr_iiwa_link_"
IIWA7_JOINTS = [
    Joint(f"lbr_iiwa_joint_{k + 1}", f"{_L}{k}", f"{_L}{k + 1}", xyz, rpy, -lim, lim, 300, 10)
    for k, (xyz, rpy, lim) in enumerate(
        [
            ("0 0 0.1575", "0 0 0", math.radians(170)),
            ("0 0 0.2025", f"{PI / 2} 0 {PI}", math.radians(120)),
            ("0 0.2045 0", f"{PI / 2} 0 {PI}", math.radians(170)),
            ("0 0 0.2155", f"{PI / 2} 0 0", math.radians(120)),
            ("0 0.1845 0", f"{-PI / 2} {PI} 0", math.radians(170)),
            ("0 0 0.2155", f"{PI / 2} 0 0", math.radians(120)),
            ("0 0.081 0", f"{-PI / 2} {PI} 0", math.radians(175)),
        ]
    )
]
IIWA7_LINKS = [
    Link(f"{_L}0", 0.1, 0.01, _cyl(0.09, 0.15), "0 0 0.075"),
    Link(f"{_L}1", 4.0, 0.1, _cyl(0.07, 0.18), "0 0 0.1"),
    Link(f"{_L}2", 4.0, 0.1, _cyl(0.07, 0.16), "0 0.07 0.0"),
    Link(f"{_L}3", 3.0, 0.1, _cyl(0.065, 0.18), "0 0 0.1"),
    Link(f"{_L}4", 2.7, 0.1, _cyl(0.065, 0.14), "0 0.06 0"),
    Link(f"{_L}5", 1.7, 0.1, _cyl(0.06, 0.16), "0 0 0.09"),
    Link(f"{_L}6", 1.8, 0.1, _cyl(0.06, 0.10), "0 0.0 0"),
    Link(f"{_L}7", 0.3, 0.1, _cyl(0.04, 0.04), "0 0 0.02"),
]


def iiwa7_like(folder: Path) -> Path:
    """``folder/iiwa7/robot.yaml`` and its URDF (the gun via ``tool:`` on link 7)."""
    d = Path(folder) / "iiwa7"
    d.mkdir(parents=True, exist_ok=True)
    (d / "model.urdf").write_text(urdf_text("lbr_iiwa", IIWA7_LINKS, IIWA7_JOINTS))
    speeds = (98, 98, 100, 130, 140, 180, 180)  # deg/s, the iiwa 7 data sheet's
    joints = "\n".join(
        f"  {j.name}: {{velocity_deg_s: {v}, acceleration_deg_s2: 400}}"
        for j, v in zip(IIWA7_JOINTS, speeds, strict=True)
    )
    (d / "robot.yaml").write_text(
        "# KUKA-iiwa-7-like test arm (tests/robots_in_code.py), the gun from tool:\n"
        f"name: iiwa7\nurdf: model.urdf\nbase_link: {_L}0\ntcp_frame: tcp\n"
        f"spray_axis: [0, 0, 1]\njoints:\n{joints}\n"
        "home_deg: [0, 30, 0, -80, 0, 70, 0]\n"
        f"tool:\n  flange: {_L}7\n  link: gun\n"
        "  pose: {xyz: [0, 0, 0.045], rpy_deg: [0, 30, 0]}\n"
        "  tcp: {xyz: [0, 0, 0.15], rpy_deg: [0, 0, 0]}\n"
        "  mass_kg: 0.8\n"
        "  collision:\n    - {box: [0.05, 0.05, 0.11], xyz: [0, 0, 0.06]}\n"
        f"self_collision:\n  - [gun, {_L}0]\n  - [gun, {_L}1]\n  - [gun, {_L}2]\n"
        "gun:\n  name: compact automatic gun, 30 deg head\n  tilt_deg: 30\n  standoff_m: 0.10\n"
        "  valve_open_delay_s: 0.04\n  valve_close_delay_s: 0.03\n"
    )
    return d / "robot.yaml"


def panel_cell(
    folder: Path,
    robot_yaml: Path,
    base_pose: str = "{xyz: [-0.45, 0, -0.1], rpy_deg: [0, 0, 0]}",
    size_m: tuple[float, float] = (0.4, 0.3),
    extra: str = "",
) -> Path:
    """A cell painting a flat panel (``size_m``, in the xy-plane, painted from +z, an OBJ in
    metres) with ``robot_yaml`` standing at ``base_pose``; ``extra`` is appended."""
    from stack.surface.demo_parts import plate

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plate(size_m[0], size_m[1]).export(folder / "panel.obj")
    cfg = folder / "cell.yaml"
    cfg.write_text(
        f"cell: {{name: {Path(robot_yaml).parent.name}-panel-cell}}\n"
        "workpiece: {mesh: panel.obj, units: m, spray_side: [0, 0, 1]}\n"
        f"robot:\n  description: {robot_yaml}\n  base_pose: {base_pose}\n"
        "paint: {model: parabolic, radius_mm: 60, target_um: 50, tolerance_um: 10}\n"
        "raster: {standoff_mm: 100, step_mm: 10, lead_mm: 60}\n"
        "planner:\n  ttoi: {method: greedy, cost: distance, retract_mm: 50}\n"
        "  timing: {control_period_s: 0.004}\n"
        "executor: {watchdog_periods: 10}\n"
        "sim: {backend: drake-sim, meshcat: false}\n" + extra
    )
    return cfg
