"""One plant builder for the planner's model and the simulated cell.

:func:`add_robot` parses the robot's (prepared) URDF into a ``MultibodyPlant``, checks the
frames robot.yaml names and welds the base at the base pose; :func:`add_environment` adds the
part (tiled into convex pieces, optionally also as one visual mesh) and obstacles on the world
body; :func:`filter_self_collision` (after ``Finalize``) filters robot-internal pairs except
the listed ones. Drake's parser warnings are captured, not printed: the caller reports one line
and writes the full text to a log (:func:`write_parser_log`).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stack.errors import ConfigError

#: name of the log file a command writes Drake's parser warnings to (in its --out)
PARSER_LOG = "drake_parser.log"


@contextmanager
def captured_drake_log(records: list[str]):
    """Collect Drake's log lines (pydrake routes spdlog to the ``drake`` logger) instead of
    printing them."""

    class _Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    logger = logging.getLogger("drake")
    saved = logger.handlers[:], logger.propagate
    logger.handlers = [_Collect(logging.WARNING)]
    logger.propagate = False
    try:
        yield records
    finally:
        logger.handlers, logger.propagate = saved


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@dataclass
class RobotInPlant:
    model: Any  # ModelInstanceIndex
    parser_warnings: tuple[str, ...]


def add_robot(plant, desc, X_WB, actuate: bool = False, effort_scale: float = 1.0) -> RobotInPlant:
    """Parse ``desc``'s URDF into ``plant``, check its frames and weld the base at ``X_WB``.

    ``actuate``: give every 1-DOF joint an actuator — Drake's own where the URDF declares a
    ``<transmission>``, else one added here with the URDF's effort limit times ``effort_scale``.
    """
    from pydrake.multibody.parsing import Parser

    records: list[str] = []
    try:
        with captured_drake_log(records):
            (model,) = Parser(plant).AddModels(str(desc.model_urdf_path))
    except Exception as exc:  # Drake raises RuntimeError with a multi-line message
        raise ConfigError(f"{desc.urdf_path}: cannot parse URDF: {_first_line(exc)}") from None
    # the user's file, not the prepared copy, is what the warnings are about
    records = [r.replace(str(desc.model_urdf_path), str(desc.urdf_path)) for r in records]
    for frame_name in (desc.base_link, desc.tcp_frame):
        if not plant.HasFrameNamed(frame_name, model):
            where = f"{desc.yaml_path}: frame '{frame_name}'"
            raise ConfigError(f"{where} not in {desc.urdf_path.name}")
    base = plant.GetFrameByName(desc.base_link, model)
    if base.body().index() == plant.world_body().index():
        raise ConfigError(f"{desc.yaml_path}: base_link '{desc.base_link}' is the world link")
    try:
        plant.WeldFrames(plant.world_frame(), base, X_WB)
    except Exception as exc:
        raise ConfigError(
            f"{desc.yaml_path}: cannot weld base_link '{desc.base_link}' at the base pose: "
            f"{_first_line(exc)}"
        ) from None
    if actuate:
        actuate_every_joint(plant, model, plant.GetBodyByName(desc.base_link, model), desc,
                            effort_scale)  # fmt: skip
    return RobotInPlant(model, tuple(records))


def actuate_every_joint(plant, model, base, desc, effort_scale: float = 1.0) -> None:
    """One actuator per 1-DOF joint of ``model`` (before ``Finalize``), in the order of the
    joints along the arm from ``base`` — a serial arm's velocity order, which the simulated
    cell's controller feeds — whatever order the URDF's transmissions come in: Drake's from a
    ``<transmission>`` (its name, effort limit, rotor inertia and gear ratio kept), else
    ``<joint>_motor`` with the URDF's effort limit times ``effort_scale``."""
    declared = {}
    for a in list(plant.GetJointActuatorIndices()):  # (per instance only once finalized)
        act = plant.get_joint_actuator(a)
        if act.model_instance() != model:
            continue
        declared[int(act.joint().index())] = (
            act.name(), act.effort_limit(), act.default_rotor_inertia(), act.default_gear_ratio()
        )  # fmt: skip
        plant.RemoveJointActuator(act)
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(model)]
    parent_of = {int(j.child_body().index()): int(j.parent_body().index()) for j in joints}

    def depth(joint) -> int:
        body, d = int(joint.child_body().index()), 0
        while body != int(base.index()) and body in parent_of and d <= len(joints):
            body, d = parent_of[body], d + 1
        return d

    efforts = urdf_effort_limits(desc.urdf_path)
    movable = [j for j in joints if j.num_velocities() == 1]
    for joint in sorted(movable, key=lambda j: (depth(j), int(j.index()))):
        if int(joint.index()) in declared:
            name, limit, rotor, gear = declared[int(joint.index())]
            act = plant.AddJointActuator(name, joint, limit)
            act.set_default_rotor_inertia(rotor)
            act.set_default_gear_ratio(gear)
        else:
            limit = efforts.get(joint.name(), math.inf) * effort_scale
            plant.AddJointActuator(f"{joint.name()}_motor", joint, limit)


def urdf_effort_limits(urdf_path: Path) -> dict[str, float]:
    """``<limit effort>`` (N·m) of every revolute joint in a URDF (inf where absent)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(urdf_path).getroot()
    out = {}
    for joint in root.iter("joint"):
        if joint.get("type") in ("revolute", "continuous"):
            lim = joint.find("limit")
            effort = float(lim.get("effort", "inf")) if lim is not None else math.inf
            out[joint.get("name")] = effort if effort > 0 else math.inf
    return out


def urdf_position_limits(desc, missing: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """``<limit lower upper>`` (rad) of the robot's joints in ``desc.joint_names`` order,
    narrowed by robot.yaml's ``position_deg``; ``±missing`` where the URDF gives none. No
    Drake: for drivers that need the limits before (or without) a plant."""
    import xml.etree.ElementTree as ET

    found = {}
    for joint in ET.parse(desc.urdf_path).getroot().iter("joint"):
        lim = joint.find("limit")
        if lim is not None and "lower" in lim.attrib and "upper" in lim.attrib:
            found[joint.get("name")] = (float(lim.get("lower")), float(lim.get("upper")))
    names = desc.joint_names
    lower = np.array([found.get(j, (-missing, missing))[0] for j in names], float)
    upper = np.array([found.get(j, (-missing, missing))[1] for j in names], float)
    if desc.position_lower is not None:
        lower = np.maximum(lower, desc.position_lower)
    if desc.position_upper is not None:
        upper = np.minimum(upper, desc.position_upper)
    return lower, upper


def _obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def tile_workpiece(mesh, tile_m: float = 0.2, thickness_m: float = 0.005) -> list[np.ndarray]:
    """Split a (possibly non-convex, open) surface mesh into convex pieces for collision.

    Faces are grouped by the grid cell (edge ``tile_m``) of their centroid; each group
    becomes the convex hull of its vertices plus the same vertices pushed ``thickness_m``
    behind the surface (against the vertex normals, i.e. away from the gun side). The union
    of the pieces covers the whole surface; each piece deviates from the surface by at most
    the sagitta of a tile (about 1.7 mm for a 0.2 m tile on a 3 m crown radius). Returns a
    list of (k, 3) point arrays, one per piece. No convex decomposition library is needed.
    """
    verts = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=int)
    if len(faces) == 0:
        raise ConfigError("workpiece mesh has no faces")
    normals = np.asarray(mesh.vertex_normals, dtype=float)
    cells = np.floor(np.asarray(mesh.triangles_center) / tile_m).astype(np.int64)
    _, group = np.unique(cells, axis=0, return_inverse=True)
    pieces = []
    for g in range(int(group.max()) + 1):
        vid = np.unique(faces[group.ravel() == g])
        pts = np.vstack([verts[vid], verts[vid] - thickness_m * normals[vid]])
        pieces.append(pts)
    return pieces


def convex_pieces(obj, tile_m: float) -> list[np.ndarray]:
    """A mesh (tiled by :func:`tile_workpiece`) or a list of meshes / (k, 3) point arrays."""
    if obj is None:
        return []
    if hasattr(obj, "faces"):
        return tile_workpiece(obj, tile_m)
    out = []
    for p in obj:
        pts = np.asarray(p.vertices if hasattr(p, "vertices") else p, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
            raise ConfigError("a convex collision piece needs at least 4 points (k, 3)")
        out.append(pts)
    return out


#: names of the frame and body that carry a movable environment (see add_environment)
ENVIRONMENT_FRAME = "spraystack_environment"


def _add_pieces(plant, pieces: list[np.ndarray], label: str, body=None) -> int:
    from pydrake.common import MemoryFile
    from pydrake.geometry import Convex, InMemoryMesh
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import CoulombFriction

    friction = CoulombFriction(0.5, 0.5)
    for i, pts in enumerate(pieces):
        pts = np.asarray(pts, float)
        if not np.all(np.isfinite(pts)):
            raise ConfigError(f"{label} piece {i}: a point is not a finite number")
        # Drake takes the hull of the points itself; a piece thinner than 1 µm in some
        # direction has none worth the name
        centred = pts - pts.mean(axis=0)
        if np.linalg.svd(centred, compute_uv=False)[-1] <= 1e-6 * np.sqrt(len(pts)):
            raise ConfigError(f"{label} piece {i} is flat; give it some thickness")
        no_faces = np.zeros((0, 3), int)
        mf = MemoryFile(_obj_text(pts, no_faces), ".obj", f"{label}_{i}.obj")
        plant.RegisterCollisionGeometry(
            body if body is not None else plant.world_body(),
            RigidTransform(),
            Convex(InMemoryMesh(mesh_file=mf)),
            f"{label}_{i}",
            friction,
        )
    return len(pieces)


@dataclass
class Environment:
    workpiece_geometry: int = 0  # collision pieces of the part
    obstacle_geometry: int = 0


def add_environment(
    plant,
    workpiece: Any = None,
    obstacles: Sequence[Any] = (),
    tile_m: float = 0.2,
    workpiece_collision: bool = True,
    workpiece_visual: bool = False,
    movable: bool = False,
) -> Environment:
    """The part and obstacles on the world body (before ``Finalize``).

    ``workpiece``: a trimesh mesh in metres in the cell frame (collision: convex tiles) or a
    list of convex pieces; ``workpiece_visual`` also adds the whole mesh as one visual.
    ``movable``: put the collision pieces on a body welded to a ``FixedOffsetFrame`` named
    :data:`ENVIRONMENT_FRAME` instead, whose pose is a context parameter — the whole cell
    can then be moved relative to the robot without rebuilding (`spraystack place`).
    """
    env = Environment()
    body = None
    if movable:
        from pydrake.math import RigidTransform
        from pydrake.multibody.tree import FixedOffsetFrame, SpatialInertia

        frame = plant.AddFrame(
            FixedOffsetFrame(ENVIRONMENT_FRAME, plant.world_frame(), RigidTransform())
        )
        instance = plant.AddModelInstance(ENVIRONMENT_FRAME)
        body = plant.AddRigidBody(f"{ENVIRONMENT_FRAME}_body", instance, SpatialInertia.Zero())
        plant.WeldFrames(frame, body.body_frame())
    if workpiece is not None and workpiece_visual and hasattr(workpiece, "faces"):
        from pydrake.common import MemoryFile
        from pydrake.geometry import InMemoryMesh, Mesh
        from pydrake.math import RigidTransform

        mf = MemoryFile(_obj_text(workpiece.vertices, workpiece.faces), ".obj", "workpiece.obj")
        plant.RegisterVisualGeometry(
            plant.world_body(),
            RigidTransform(),
            Mesh(InMemoryMesh(mesh_file=mf)),
            "workpiece",
            np.array([0.75, 0.75, 0.78, 1.0]),
        )
    if workpiece_collision:
        pieces = convex_pieces(workpiece, tile_m)
        env.workpiece_geometry = _add_pieces(plant, pieces, "workpiece", body)
    obstacle_pieces = convex_pieces(list(obstacles), tile_m)
    env.obstacle_geometry = _add_pieces(plant, obstacle_pieces, "obstacle", body)
    return env


def filter_self_collision(plant, scene_graph, model, desc, allowed: bool = True) -> None:
    """After ``Finalize``: filter every robot-internal pair, then (``allowed``) re-allow the
    ``self_collision`` pairs of robot.yaml."""
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    def geoms(body):
        return plant.GetCollisionGeometriesForBody(body)

    robot_geoms = [g for b in plant.GetBodyIndices(model) for g in geoms(plant.get_body(b))]
    cfm = scene_graph.collision_filter_manager()
    if robot_geoms:
        cfm.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(robot_geoms)))
    if not allowed:
        return
    for a, b in desc.self_collision_pairs:
        for link in (a, b):
            if not plant.HasBodyNamed(link, model):
                raise ConfigError(f"{desc.yaml_path}: self_collision link '{link}' not in URDF")
        ga = geoms(plant.GetBodyByName(a, model))
        gb = geoms(plant.GetBodyByName(b, model))
        if ga and gb:
            cfm.Apply(CollisionFilterDeclaration().AllowBetween(GeometrySet(ga), GeometrySet(gb)))


_NUMBERS = r"[-+]?[0-9][0-9.eE+-]*(?:\s+[-+]?[0-9][0-9.eE+-]*)*"
_INERTIA = re.compile(rf"principal moments of inertia:\s*(?P<m>{_NUMBERS})\s+(?P<why>[^.]+)")


def warning_line(warning: str, limit: int = 140) -> str:
    """One of Drake's parser warnings as one short line: the file by its name, whitespace
    (a printed inertia matrix) folded, an inertia complaint as its principal moments."""
    text = re.sub(r"\S*/([^/\s:]+):(\d+): warning: ", r"\1:\2: ", warning.strip())
    text = " ".join(text.split())
    m = _INERTIA.search(text) if "CouldBePhysicallyValid" in text else None
    if m:
        where = text.split(": ", 1)[0] if re.match(r"[^ ]+:\d+: ", text) else ""
        head = f"{where}: " if where else ""
        text = f"{head}a link's inertia is not physical (principal moments {m['m']} {m['why']})"
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


def parser_summary(warnings: Sequence[str], log: Path | str | None = None) -> str | None:
    """One line for all of Drake's parser warnings (None if there were none): how many, how
    many kinds, the first in one short line, and where they all are."""
    if not warnings:
        return None
    lines = [warning_line(w) for w in warnings]
    kinds = len({re.sub(r"^[^ ]+:\d+: ", "", ln) for ln in lines})
    count = f"{len(warnings)} warning" + ("s" if len(warnings) > 1 else "")
    if kinds > 1:
        count += f" of {kinds} kinds"
    where = f"; all in {log}" if log else ""
    return f"Drake's URDF parser gave {count} (first: {lines[0]}){where}"


def write_parser_log(out: Path, warnings: Sequence[str]) -> Path | None:
    """Drake's parser warnings, in full, to ``out/drake_parser.log`` (nothing if none)."""
    if not warnings:
        return None
    from stack.io import write_text_atomic

    path = Path(out) / PARSER_LOG
    write_text_atomic(path, "\n".join(warnings) + "\n")
    return path
