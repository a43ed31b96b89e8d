"""Robot descriptions (``robots/<name>/robot.yaml`` + URDF) and the Drake model of a cell.

A robot is described by a small YAML file next to its URDF (see ``docs/robot.md``):
joint velocity / acceleration limits, home position, the TCP frame at the gun nozzle,
the spray axis in that frame and gun parameters. :func:`load_robot_description` reads
and validates it without Drake; :func:`build_robot_model` welds the robot into a cell
(base pose), optionally adds the workpiece and other obstacles as collision geometry,
and returns a :class:`RobotModel` wrapping a Drake ``MultibodyPlant`` + ``SceneGraph``.

Units inside: metres, radians, seconds. The YAML uses degrees where marked ``_deg``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from stack.errors import ConfigError
from stack.io import shipped_dir
from stack.motion.plant import tile_workpiece  # noqa: F401  (re-exported)
from stack.motion.urdf import ToolMount, check_keys, parse_tool, prepare_urdf

#: Name of the movable IK target frame the model adds to the plant (see kinematics).
IK_TARGET_FRAME = "spraystack_ik_target"


@dataclass(frozen=True)
class RobotId:
    """Identity of a robot model: its name and the SHA-256 of its URDF bytes."""

    name: str
    urdf_sha256: str

    def to_dict(self) -> dict[str, str]:
        return {"name": self.name, "urdf_sha256": self.urdf_sha256}


@dataclass(frozen=True)
class GunSpec:
    """Spray gun mounted on the flange (geometry lives in the URDF, timing here)."""

    name: str = "spray gun"
    tilt_deg: float = 45.0  # angle between spray axis and flange (last joint) axis
    standoff_m: float = 0.10  # nominal nozzle-to-surface distance
    valve_open_delay_s: float = 0.05  # command-to-spray delay when opening
    valve_close_delay_s: float = 0.03  # command-to-stop delay when closing
    # paint and air set-points for the planned film (stack.motion.setpoints); None: none
    flow_fraction: float | None = None  # of the supply's full flow, or flow_ml_min with
    flow_ml_min: float | None = None  # the supply's full flow
    full_flow_ml_min: float | None = None
    atomising_air: float | None = None  # fraction of full atomising air
    fan_air: float | None = None  # fraction of full fan air


@dataclass(frozen=True)
class RobotDescription:
    """Validated content of a ``robot.yaml`` (no Drake objects; cheap to pass around)."""

    name: str
    yaml_path: Path
    urdf_path: Path
    base_link: str
    tcp_frame: str
    spray_axis: np.ndarray  # (3,) unit spray direction in the TCP frame
    joint_names: tuple[str, ...]
    velocity_limits: np.ndarray  # (n,) rad/s
    acceleration_limits: np.ndarray  # (n,) rad/s^2
    home: np.ndarray  # (n,) rad
    position_lower: np.ndarray | None  # (n,) rad, optional narrowing of the URDF limits
    position_upper: np.ndarray | None
    gun: GunSpec
    self_collision_pairs: tuple[tuple[str, str], ...] = ()
    urdf_sha256: str = ""
    #: the URDF handed to Drake: ``urdf_path`` itself, or its prepared copy (stack.motion.urdf)
    model_urdf_path: Path | None = None
    urdf_changes: tuple[str, ...] = ()
    package_path: tuple[Path, ...] = ()
    tool: ToolMount | None = None

    def __post_init__(self) -> None:
        if self.model_urdf_path is None:
            object.__setattr__(self, "model_urdf_path", self.urdf_path)

    @property
    def robot_id(self) -> RobotId:
        return RobotId(self.name, self.urdf_sha256)


#: the keys of robot.yaml (docs/robot.md), and of each entry of its ``joints``
ROBOT_YAML_KEYS = (
    "name", "urdf", "base_link", "tcp_frame", "spray_axis", "joints", "home_deg", "gun",
    "self_collision", "package_path", "tool",
)  # fmt: skip
JOINT_KEYS = ("velocity_deg_s", "acceleration_deg_s2", "position_deg")


def _fail(path: Path, msg: str) -> ConfigError:
    return ConfigError(f"{path}: {msg}")


def _num(path: Path, where: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(path, f"{where} must be a number, got {value!r}")
    if positive and value <= 0:
        raise _fail(path, f"{where} must be > 0, got {value!r}")
    return float(value)


def load_robot_description(yaml_path: str | Path) -> RobotDescription:
    """Read and validate ``robot.yaml``; the URDF path in it is relative to the YAML file."""
    path = Path(yaml_path).resolve()
    if not path.is_file():
        raise ConfigError(f"robot description not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise _fail(path, f"not valid YAML ({exc.__class__.__name__})") from exc
    if not isinstance(data, dict):
        raise _fail(path, "top level must be a mapping")
    check_keys(path, "", data, ROBOT_YAML_KEYS)  # a misspelled key before the one it misses
    for key in ("name", "urdf", "tcp_frame", "base_link", "joints", "home_deg"):
        if key not in data:
            raise _fail(path, f"missing key '{key}'")
    urdf_path = (path.parent / str(data["urdf"])).resolve()
    if not urdf_path.is_file():
        raise _fail(path, f"urdf '{data['urdf']}' not found at {urdf_path}")
    urdf_bytes = urdf_path.read_bytes()
    search = _package_search(path, urdf_path, data.get("package_path", []))
    joints = data["joints"]
    if not isinstance(joints, dict) or not joints:
        raise _fail(path, "'joints' must map joint name -> {velocity_deg_s, acceleration_deg_s2}")
    names, vel, acc, lo, hi = [], [], [], [], []
    any_pos = False
    for jname, spec in joints.items():
        if not isinstance(spec, dict):
            raise _fail(path, f"joints.{jname} must be a mapping")
        check_keys(path, f"joints.{jname}", spec, JOINT_KEYS)
        for key in ("velocity_deg_s", "acceleration_deg_s2"):
            if key not in spec:
                raise _fail(path, f"joints.{jname} missing '{key}'")
        names.append(str(jname))
        vel.append(
            math.radians(_num(path, f"joints.{jname}.velocity_deg_s", spec["velocity_deg_s"], True))
        )
        acc.append(
            math.radians(
                _num(path, f"joints.{jname}.acceleration_deg_s2", spec["acceleration_deg_s2"], True)
            )
        )
        if "position_deg" in spec:
            pos = spec["position_deg"]
            if not isinstance(pos, list) or len(pos) != 2:
                raise _fail(path, f"joints.{jname}.position_deg must be [lower, upper]")
            a, b = (_num(path, f"joints.{jname}.position_deg", v) for v in pos)
            if a >= b:
                raise _fail(path, f"joints.{jname}.position_deg lower must be < upper")
            lo.append(math.radians(a))
            hi.append(math.radians(b))
            any_pos = True
        else:
            lo.append(-math.inf)
            hi.append(math.inf)
    home = data["home_deg"]
    if not isinstance(home, list) or len(home) != len(names):
        raise _fail(path, f"home_deg must list {len(names)} angles (one per joint)")
    home_rad = np.radians([_num(path, "home_deg", v) for v in home])
    axis = np.asarray(data.get("spray_axis", [0.0, 0.0, 1.0]), dtype=float)
    if axis.shape != (3,) or not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
        raise _fail(path, "spray_axis must be a non-zero [x, y, z] in the TCP frame")
    gun_data = data.get("gun", {}) or {}
    if not isinstance(gun_data, dict):
        raise _fail(path, "'gun' must be a mapping")
    check_keys(path, "gun", gun_data, GunSpec.__dataclass_fields__)
    gun_kwargs: dict[str, Any] = {}
    for k, v in gun_data.items():
        gun_kwargs[k] = str(v) if k == "name" else _num(path, f"gun.{k}", v)
    pairs = []
    for pair in data.get("self_collision", []) or []:
        if not isinstance(pair, list) or len(pair) != 2:
            raise _fail(path, "self_collision entries must be [link_a, link_b]")
        pairs.append((str(pair[0]), str(pair[1])))
    tcp_frame = str(data["tcp_frame"])
    tool = None
    identity = urdf_bytes
    if data.get("tool") is not None:
        tool = parse_tool(path, data["tool"], tcp_frame, search)
        identity += json.dumps(tool.to_dict(), sort_keys=True).encode()
    prepared = prepare_urdf(urdf_path, path, str(data["base_link"]), tcp_frame, search, tool)
    return RobotDescription(
        name=str(data["name"]),
        yaml_path=path,
        urdf_path=urdf_path,
        base_link=str(data["base_link"]),
        tcp_frame=str(data["tcp_frame"]),
        spray_axis=axis / np.linalg.norm(axis),
        joint_names=tuple(names),
        velocity_limits=np.array(vel),
        acceleration_limits=np.array(acc),
        home=home_rad,
        position_lower=np.array(lo) if any_pos else None,
        position_upper=np.array(hi) if any_pos else None,
        gun=GunSpec(**gun_kwargs),
        self_collision_pairs=tuple(pairs),
        urdf_sha256=hashlib.sha256(identity).hexdigest(),
        model_urdf_path=prepared.path,
        urdf_changes=prepared.changes,
        package_path=tuple(search),
        tool=tool,
    )


def _package_search(yaml_path: Path, urdf_path: Path, extra: Any) -> list[Path]:
    """Folders ``package://`` URIs are looked up in: robot.yaml's ``package_path`` (relative
    to the YAML), then the robot's folder, the URDF's folder and their parents."""
    if isinstance(extra, str):
        extra = [extra]
    if not isinstance(extra, list) or not all(isinstance(e, str) for e in extra):
        raise _fail(yaml_path, "package_path must be a folder or a list of folders")
    out: list[Path] = []
    for e in extra:
        p = (yaml_path.parent / e).resolve()
        if not p.is_dir():
            raise _fail(yaml_path, f"package_path: folder {e} not found at {p}")
        out.append(p)
    for folder in (yaml_path.parent, urdf_path.parent):
        for p in (folder, *list(folder.parents)[:3]):
            if p not in out:
                out.append(p)
    return out


def as_transform(pose: Any = None):
    """A ``RigidTransform`` from None (identity), a RigidTransform, a 4x4 matrix or a
    mapping ``{xyz: [m, m, m], rpy_deg: [deg, deg, deg]}``."""
    from pydrake.math import RigidTransform, RollPitchYaw

    if pose is None:
        return RigidTransform()
    if isinstance(pose, RigidTransform):
        return pose
    if isinstance(pose, dict):
        xyz = np.asarray(pose.get("xyz", [0, 0, 0]), dtype=float)
        rpy = np.radians(np.asarray(pose.get("rpy_deg", [0, 0, 0]), dtype=float))
        if xyz.shape != (3,) or rpy.shape != (3,):
            raise ConfigError("pose needs xyz: [x, y, z] and rpy_deg: [r, p, y]")
        return RigidTransform(RollPitchYaw(rpy), xyz)
    m = np.asarray(pose, dtype=float)
    if m.shape != (4, 4):
        raise ConfigError(f"pose must be a 4x4 matrix, got shape {m.shape}")
    return RigidTransform(m)


@dataclass
class RobotModel:
    """A robot welded into a cell, as a Drake diagram (MultibodyPlant + SceneGraph).

    Joint arrays (limits, home, q) are in the plant's position order, which is also
    ``joint_names`` order. ``workpiece_geometry`` counts the collision pieces added.
    """

    description: RobotDescription
    diagram: Any
    plant: Any
    scene_graph: Any
    X_WB: Any  # base pose in the cell (world) frame, RigidTransform
    joint_names: tuple[str, ...]
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limits: np.ndarray
    acceleration_limits: np.ndarray
    home: np.ndarray
    spray_axis: np.ndarray  # in TCP frame
    workpiece_geometry: int = 0
    obstacle_geometry: int = 0
    parser_warnings: tuple[str, ...] = ()  # Drake's, captured (see stack.motion.plant)
    _context: Any = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.description.name

    @property
    def robot_id(self) -> RobotId:
        return self.description.robot_id

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def tcp_frame(self):
        return self.plant.GetFrameByName(self.description.tcp_frame)

    @property
    def has_collision_environment(self) -> bool:
        return self.workpiece_geometry + self.obstacle_geometry > 0

    def create_context(self):
        """(diagram_context, plant_context): a fresh context pair for queries / IK."""
        dctx = self.diagram.CreateDefaultContext()
        return dctx, self.plant.GetMyMutableContextFromRoot(dctx)

    def _ctx(self):
        if self._context is None:
            self._context = self.create_context()
        return self._context[1]

    def fk(self, q: np.ndarray):
        """Pose of the TCP in the cell frame (RigidTransform)."""
        ctx = self._ctx()
        self.plant.SetPositions(ctx, np.asarray(q, dtype=float))
        return self.plant.CalcRelativeTransform(ctx, self.plant.world_frame(), self.tcp_frame)

    def tcp_points_axes(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (N, 3) and spray directions (N, 3) in the cell frame."""
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        pts = np.empty((len(qs), 3))
        axes = np.empty((len(qs), 3))
        for i, q in enumerate(qs):
            X = self.fk(q)
            pts[i] = X.translation()
            axes[i] = X.rotation().matrix() @ self.spray_axis
        return pts, axes

    def tcp_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Translational Jacobian (3, n) of the TCP origin in the cell frame."""
        from pydrake.multibody.tree import JacobianWrtVariable

        ctx = self._ctx()
        self.plant.SetPositions(ctx, np.asarray(q, dtype=float))
        w = self.plant.world_frame()
        return self.plant.CalcJacobianTranslationalVelocity(
            ctx, JacobianWrtVariable.kQDot, self.tcp_frame, np.zeros(3), w, w
        )

    def tcp_motion(self, qs: np.ndarray, qds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (N, 3) and linear velocities (N, 3) for joint positions and rates
        (or any joint-space tangent, e.g. dq/ds) — one Drake pass per row."""
        from pydrake.multibody.tree import JacobianWrtVariable

        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        qds = np.atleast_2d(np.asarray(qds, dtype=float))
        ctx = self._ctx()
        plant, w, tcp = self.plant, self.plant.world_frame(), self.tcp_frame
        kq, zero = JacobianWrtVariable.kQDot, np.zeros(3)
        pos = np.empty((len(qs), 3))
        vel = np.empty((len(qs), 3))
        for i in range(len(qs)):
            plant.SetPositions(ctx, qs[i])
            pos[i] = plant.CalcRelativeTransform(ctx, w, tcp).translation()
            vel[i] = plant.CalcJacobianTranslationalVelocity(ctx, kq, tcp, zero, w, w) @ qds[i]
        return pos, vel

    def clearance(self, q: np.ndarray | None = None, plant_context=None, max_distance=0.1):
        """Smallest signed distance (m) among collision candidate pairs within
        ``max_distance``, and the pair's body names; (inf, None) if none is that close."""
        ctx = plant_context if plant_context is not None else self._ctx()
        if q is not None:
            self.plant.SetPositions(ctx, np.asarray(q, dtype=float))
        query = self.plant.get_geometry_query_input_port().Eval(ctx)
        pairs = query.ComputeSignedDistancePairwiseClosestPoints(max_distance)
        if not pairs:
            return math.inf, None
        best = min(pairs, key=lambda p: p.distance)
        inspector = query.inspector()
        return float(best.distance), tuple(
            self._geometry_owner(inspector, g) for g in (best.id_A, best.id_B)
        )

    def _geometry_owner(self, inspector, geometry_id) -> str:
        """A robot body's name, or "workpiece" / "obstacle" for the cell's geometry."""
        from stack.motion.plant import ENVIRONMENT_FRAME

        body = self.plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
        cell = body.index() == self.plant.world_body().index()
        if not cell and body.name() != f"{ENVIRONMENT_FRAME}_body":
            return body.name()
        return inspector.GetName(geometry_id).rsplit("::", 1)[-1].rsplit("_", 1)[0]


def build_robot_model(
    description: RobotDescription | str | Path,
    base_pose: Any = None,
    workpiece: Any = None,
    obstacles: Sequence[Any] = (),
    tile_m: float = 0.2,
    movable_environment: bool = False,
) -> RobotModel:
    """Weld the robot at ``base_pose`` (cell frame) and add collision geometry.

    ``workpiece``: a trimesh mesh in metres in the cell frame (tiled into convex pieces by
    :func:`tile_workpiece`) or a list of meshes / (k, 3) point arrays taken as convex pieces.
    ``obstacles``: further convex pieces (meshes or point arrays), e.g. a floor or booth wall.
    Robot self-collision is filtered except for ``self_collision`` pairs in the YAML.
    ``movable_environment``: the part and obstacles can be moved against the robot per context
    (see :func:`stack.motion.plant.add_environment`).
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import FixedOffsetFrame
    from pydrake.systems.framework import DiagramBuilder

    from stack.motion.plant import add_environment, add_robot, filter_self_collision

    desc = (
        description
        if isinstance(description, RobotDescription)
        else load_robot_description(description)
    )
    X_WB = as_transform(base_pose)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    robot = add_robot(plant, desc, X_WB)
    model = robot.model
    plant.AddFrame(FixedOffsetFrame(IK_TARGET_FRAME, plant.world_frame(), RigidTransform()))
    env = add_environment(plant, workpiece, obstacles, tile_m, movable=movable_environment)
    plant.Finalize()
    filter_self_collision(plant, scene_graph, model, desc)
    diagram = builder.Build()

    _, plant_names, order = plant_joints(plant, model, desc)
    lower, upper = position_limits(plant, desc, order)
    home = desc.home[order]
    if np.any(home < lower - 1e-9) or np.any(home > upper + 1e-9):
        raise ConfigError(f"{desc.yaml_path}: home_deg is outside the joint position limits")
    return RobotModel(
        description=desc,
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        X_WB=X_WB,
        joint_names=tuple(plant_names),
        position_lower=lower,
        position_upper=upper,
        velocity_limits=desc.velocity_limits[order],
        acceleration_limits=desc.acceleration_limits[order],
        home=home,
        spray_axis=desc.spray_axis.copy(),
        workpiece_geometry=env.workpiece_geometry,
        obstacle_geometry=env.obstacle_geometry,
        parser_warnings=robot.parser_warnings,
    )


#: Folder holding the robots shipped with spray-stack.
ROBOTS_DIR = shipped_dir("robots")


def plant_joints(plant, model, desc: RobotDescription):
    """Movable joints of ``model`` in plant position order, their names, and for each the
    index of that joint in ``desc.joint_names`` (YAML arrays are re-ordered by it)."""
    n = plant.num_positions()
    names = [""] * n
    joints = [None] * n
    for j in plant.GetJointIndices(model):
        joint = plant.get_joint(j)
        if joint.num_positions() == 1:
            names[joint.position_start()] = joint.name()
            joints[joint.position_start()] = joint
        elif joint.num_positions() > 1:
            raise ConfigError(f"{desc.urdf_path.name}: joint '{joint.name()}' is not 1-DOF")
    extra = [j for j in desc.joint_names if j not in names]
    missing = [j for j in names if j not in desc.joint_names]
    if extra:
        close = (
            missing
            if len(extra) == len(missing) == 1
            # the one left over
            else (difflib.get_close_matches(extra[0], missing or names, n=1, cutoff=0.5))
        )
        hint = f" — did you mean {close[0]!r}?" if close else f" (its joints: {', '.join(names)})"
        raise ConfigError(
            f"{desc.yaml_path}: joints.{extra[0]}: no such movable joint in "
            f"{desc.urdf_path.name}{hint}"
        )
    if missing:
        raise ConfigError(
            f"{desc.yaml_path}: joints: {', '.join(missing)} of {desc.urdf_path.name} missing "
            "(every movable joint needs velocity_deg_s and acceleration_deg_s2)"
        )
    return joints, names, [desc.joint_names.index(nm) for nm in names]


def position_limits(plant, desc: RobotDescription, order) -> tuple[np.ndarray, np.ndarray]:
    """URDF position limits, narrowed by the YAML's ``position_deg`` where given."""
    lower = plant.GetPositionLowerLimits().copy()
    upper = plant.GetPositionUpperLimits().copy()
    if desc.position_lower is not None:
        lower = np.maximum(lower, desc.position_lower[order])
        upper = np.minimum(upper, desc.position_upper[order])
    finite = np.isfinite(lower) & np.isfinite(upper)
    open_ = [desc.joint_names[k] for i, k in enumerate(order) if not finite[i]]
    if open_:
        j = open_[0]
        more = f" (and {', '.join(open_[1:])})" if len(open_) > 1 else ""
        raise ConfigError(
            f"{desc.urdf_path.name}: joint '{j}'{more} has no finite position limits; add "
            f'<limit lower=".." upper=".."/> to it or joints.{j}.position_deg: [lo, hi] to '
            f"{desc.yaml_path.name}"
        )
    return lower, upper


def builtin_robot_yaml(name: str) -> Path:
    """Path of ``robots/<name>/robot.yaml`` shipped in the repository."""
    p = ROBOTS_DIR / name / "robot.yaml"
    if not p.is_file():
        avail = sorted(d.name for d in ROBOTS_DIR.iterdir() if (d / "robot.yaml").is_file())
        raise ConfigError(f"no built-in robot '{name}' (available: {', '.join(avail)})")
    return p
