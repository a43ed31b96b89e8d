"""A user's URDF as Drake takes it, without editing the user's file.

URDFs exported from ROS packages carry what Drake refuses or we must not use as is:
``package://`` mesh URIs, STL meshes, a ``world`` link welded by a fixed ``world_joint``,
and no gun. :func:`prepare_urdf` writes a copy into the cache (``$SPRAYSTACK_CACHE`` or
``~/.cache/spray-stack``) in which

* ``package://PKG/...`` and ``file://`` URIs are resolved to files: PKG is looked up in the
  robot's folder, its parents and the ``package_path`` folders of robot.yaml (a folder named
  PKG, or one whose ``package.xml`` names it) — never the network;
* meshes Drake cannot read (STL, PLY, ...) are converted once with trimesh to OBJ (cached by
  content);
* a ``world`` link and the fixed joint from it to ``base_link`` are dropped: the cell config
  places the base;
* the gun of robot.yaml's ``tool`` section is added as a link on the flange, with its
  collision geometry, and the TCP frame as a fixed child of the gun.

* ``<transmission>`` blocks Drake would refuse are mended: the planner needs no actuators,
  so a ROS package's transmission mistakes never stop a plan. One that names no joint, a
  joint the URDF lacks or a fixed one, a joint an earlier transmission drives already, no
  actuator or no type is dropped (the simulated cell drives that joint itself); an actuator
  name that is empty or already taken (the public xArm6 URDF's ``tran4`` names ``motor3``) is
  renamed ``<joint>_motor``. A missing ``hardwareInterface`` is left as it is (Drake reads
  none).

A URDF that needs none of this is used as it is. Each change is one phrase of
:attr:`PreparedUrdf.changes` and one :class:`UrdfNote` warning (the CLI prints it as a
``note:`` line). Sound ``<transmission>`` elements stay: Drake makes actuators of them, and
the sim uses those (see :mod:`stack.motion.plant`).
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stack.errors import ConfigError, Note
from stack.io import write_text_atomic

#: mesh formats Drake's parser takes as they are; others are converted to OBJ
DRAKE_MESHES = {".obj", ".gltf", ".glb", ".vtk"}
#: bump when the prepared text changes for the same inputs
_PREPARE_VERSION = 2


class UrdfNote(Note):
    """What the prepared copy changed in the user's URDF (one line each)."""


@dataclass(frozen=True)
class ToolShape:
    """One collision (and visual) shape of the gun, in the gun link's frame."""

    kind: str  # box | cylinder | sphere | mesh
    size: tuple[float, ...]  # box: x y z; cylinder: radius length; sphere: radius
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad
    mesh: str = ""  # mesh file (resolved path) for kind "mesh"


@dataclass(frozen=True)
class ToolMount:
    """A gun mounted on the flange link by robot.yaml (the URDF stays as the user has it)."""

    flange: str  # link the gun is fixed to
    link: str  # name of the gun link added
    xyz: tuple[float, float, float]  # gun frame in the flange frame, m
    rpy: tuple[float, float, float]  # rad
    tcp_xyz: tuple[float, float, float]  # TCP frame in the gun frame, m
    tcp_rpy: tuple[float, float, float]
    mass_kg: float
    shapes: tuple[ToolShape, ...]

    def to_dict(self) -> dict:
        return json.loads(json.dumps(self, default=lambda o: o.__dict__))


def check_keys(path: Path, where: str, data: dict, known) -> None:
    """robot.yaml's keys as the cell file's are told (stack.scenario.errors): the first
    unknown key as typed, with the nearest known one — ``PATH: joints.joint_1: unknown key
    'velocity_deg' — did you mean 'velocity_deg_s'?``."""
    unknown = [k for k in data if k not in known]
    if not unknown:
        return
    key, known = str(unknown[0]), sorted(known)
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    text = (
        f"unknown key {key!r} — did you mean {close[0]!r}?"
        if close
        else (f"unknown key {key!r} (known: {', '.join(known)})")
    )
    more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
    raise ConfigError(f"{path}: {where + ': ' if where else ''}{text}{more}")


def _vec3(path: Path, where: str, value: Any, degrees: bool = False) -> tuple[float, ...]:
    arr = np.asarray(value if value is not None else [0, 0, 0], dtype=object)
    if arr.shape != (3,) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in arr
    ):
        raise ConfigError(f"{path}: {where} must be [x, y, z] numbers, got {value!r}")
    out = tuple(float(v) for v in arr)
    return tuple(math.radians(v) for v in out) if degrees else out


def _pose(path: Path, where: str, data: Any) -> tuple[tuple, tuple]:
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: {where} must be {{xyz: [m, m, m], rpy_deg: [deg, deg, deg]}}")
    check_keys(path, where, data, ("xyz", "rpy_deg"))
    return _vec3(path, f"{where}.xyz", data.get("xyz")), _vec3(
        path, f"{where}.rpy_deg", data.get("rpy_deg"), degrees=True
    )


_SHAPES = {"box": 3, "cylinder": 2, "sphere": 1, "mesh": 0}


def parse_tool(path: Path, data: Any, tcp_frame: str, search: list[Path]) -> ToolMount:
    """robot.yaml's ``tool`` section: the gun on the flange, its collision shapes, the TCP."""
    known = {"flange", "link", "pose", "tcp", "mass_kg", "collision"}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: tool must be a mapping with keys {sorted(known)}")
    check_keys(path, "tool", data, known)
    if not isinstance(data.get("flange"), str):
        raise ConfigError(f"{path}: tool.flange: name the flange link the gun is mounted on")
    xyz, rpy = _pose(path, "tool.pose", data.get("pose"))
    tcp_xyz, tcp_rpy = _pose(path, "tool.tcp", data.get("tcp"))
    mass = data.get("mass_kg", 1.0)
    if isinstance(mass, bool) or not isinstance(mass, int | float) or not 0 <= mass < 1e3:
        raise ConfigError(f"{path}: tool.mass_kg must be a number in [0, 1000), got {mass!r}")
    shapes = []
    for i, spec in enumerate(data.get("collision") or []):
        where = f"tool.collision.{i}"
        kinds = [k for k in _SHAPES if isinstance(spec, dict) and k in spec]
        if len(kinds) == 1:
            check_keys(path, where, spec, (kinds[0], "xyz", "rpy_deg"))
        if len(kinds) != 1:
            raise ConfigError(
                f"{path}: {where} needs one of box: [x, y, z], cylinder: [radius, length], "
                "sphere: radius, mesh: FILE (plus xyz, rpy_deg)"
            )
        kind = kinds[0]
        sxyz, srpy = _pose(path, where, {k: spec[k] for k in ("xyz", "rpy_deg") if k in spec})
        mesh, size = "", ()
        if kind == "mesh":
            mesh = str(resolve_uri(str(spec["mesh"]), path.parent, search, f"{path}: {where}"))
        else:
            raw = spec[kind] if isinstance(spec[kind], list) else [spec[kind]]
            ok = len(raw) == _SHAPES[kind] and all(
                isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < 10 for v in raw
            )
            if not ok:
                raise ConfigError(
                    f"{path}: {where}.{kind} needs {_SHAPES[kind]} sizes in m (> 0), got "
                    f"{spec[kind]!r}"
                )
            size = tuple(float(v) for v in raw)
        shapes.append(ToolShape(kind, size, sxyz, srpy, mesh))
    return ToolMount(
        flange=data["flange"],
        link=str(data.get("link", "gun")),
        xyz=xyz,
        rpy=rpy,
        tcp_xyz=tcp_xyz,
        tcp_rpy=tcp_rpy,
        mass_kg=float(mass),
        shapes=tuple(shapes),
    )


def cache_dir() -> Path:
    """Where prepared URDFs and converted meshes go."""
    env = os.environ.get("SPRAYSTACK_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "spray-stack"


def _package_dirs(name: str, search: list[Path]) -> list[Path]:
    found = []
    for root in search:
        for cand in (root, root / name):
            if not cand.is_dir():
                continue
            xml = cand / "package.xml"
            named = cand.name == name
            if xml.is_file():
                try:
                    named = ET.parse(xml).getroot().findtext("name", "").strip() == name
                except ET.ParseError:
                    pass
            if named and cand not in found:
                found.append(cand)
    return found


def resolve_uri(uri: str, base: Path, search: list[Path], where: str) -> Path:
    """A mesh reference as a file: ``package://PKG/rel``, ``file://abs`` or a relative path
    (to ``base``). ConfigError naming ``where`` and the folders searched if it is missing."""
    if uri.startswith("package://"):
        rest = uri[len("package://") :]
        pkg, _, rel = rest.partition("/")
        dirs = _package_dirs(pkg, search)
        for d in dirs:
            if (d / rel).is_file():
                return (d / rel).resolve()
        looked = ", ".join(str(s) for s in search)
        if not dirs:
            raise ConfigError(
                f"{where}: {uri}: package '{pkg}' not found (searched {looked}); add its "
                "parent folder to package_path in robot.yaml"
            )
        raise ConfigError(f"{where}: {uri}: no file '{rel}' in package '{pkg}' ({dirs[0]})")
    if uri.startswith("file://"):
        p = Path(uri[len("file://") :])
    elif "://" in uri:
        raise ConfigError(f"{where}: {uri}: only package://, file:// and paths are read")
    else:
        p = Path(uri) if Path(uri).is_absolute() else base / uri
    if not p.is_file():
        raise ConfigError(f"{where}: mesh {uri} not found at {p}")
    return p.resolve()


def _convert_mesh(src: Path, where: str) -> Path:
    """``src`` as an OBJ file in the cache (converted once per content)."""
    data = src.read_bytes()
    out = cache_dir() / "meshes" / f"{hashlib.sha256(data).hexdigest()[:20]}.obj"
    if out.is_file():
        return out
    import trimesh

    try:
        mesh = trimesh.load(src, force="mesh")
    except Exception as exc:
        raise ConfigError(f"{where}: cannot read mesh {src} ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"{where}: mesh {src} has no triangles")
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    write_text_atomic(out, "\n".join(lines) + "\n")
    return out


def _origin(parent: ET.Element, xyz, rpy) -> None:
    ET.SubElement(
        parent,
        "origin",
        xyz=" ".join(f"{v:.12g}" for v in xyz),
        rpy=" ".join(f"{v:.12g}" for v in rpy),
    )


def _add_tool(root: ET.Element, tool: ToolMount, tcp_frame: str, where: str) -> None:
    links = {link.get("name") for link in root.iter("link")}
    if tool.flange not in links:
        raise ConfigError(f"{where}: tool.flange: no link '{tool.flange}' in the URDF")
    for name in (tool.link, tcp_frame):
        if name in links:
            raise ConfigError(
                f"{where}: the URDF already has a link '{name}'; drop tool: from robot.yaml or "
                "rename tool.link / tcp_frame"
            )
    gun = ET.SubElement(root, "link", name=tool.link)
    if tool.mass_kg > 0:
        inertial = ET.SubElement(gun, "inertial")
        ET.SubElement(inertial, "mass", value=f"{tool.mass_kg:.9g}")
        i = f"{tool.mass_kg * 0.01**2:.9g}"  # a compact gun: 1 cm radius of gyration
        ET.SubElement(inertial, "inertia", ixx=i, iyy=i, izz=i, ixy="0", ixz="0", iyz="0")
    for shape in tool.shapes:
        for tag in ("visual", "collision"):
            el = ET.SubElement(gun, tag)
            _origin(el, shape.xyz, shape.rpy)
            geom = ET.SubElement(el, "geometry")
            if shape.kind == "box":
                ET.SubElement(geom, "box", size=" ".join(f"{v:.9g}" for v in shape.size))
            elif shape.kind == "cylinder":
                r, length = shape.size
                ET.SubElement(geom, "cylinder", radius=f"{r:.9g}", length=f"{length:.9g}")
            elif shape.kind == "sphere":
                ET.SubElement(geom, "sphere", radius=f"{shape.size[0]:.9g}")
            else:
                ET.SubElement(geom, "mesh", filename=shape.mesh)
    for parent, child, xyz, rpy in (
        (tool.flange, tool.link, tool.xyz, tool.rpy),
        (tool.link, tcp_frame, tool.tcp_xyz, tool.tcp_rpy),
    ):
        if child == tcp_frame:
            ET.SubElement(root, "link", name=tcp_frame)
        joint = ET.SubElement(root, "joint", name=f"spraystack_{parent}_to_{child}", type="fixed")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=child)
        _origin(joint, xyz, rpy)


def _drop_world(root: ET.Element, base_link: str, where: str) -> bool:
    """Remove a ``world`` link and the fixed joint(s) welding ``base_link`` to it."""
    world = [link for link in root.findall("link") if link.get("name") == "world"]
    if not world:
        return False
    for joint in root.findall("joint"):
        parent = joint.find("parent")
        if parent is None or parent.get("link") != "world":
            continue
        child = joint.find("child")
        child_name = child.get("link") if child is not None else None
        if joint.get("type") != "fixed":
            raise ConfigError(
                f"{where}: joint '{joint.get('name')}' moves '{child_name}' against the world "
                f"link ({joint.get('type')}); the base must be fixed"
            )
        if child_name != base_link:
            raise ConfigError(
                f"{where}: joint '{joint.get('name')}' welds '{child_name}' to the world link; "
                f"set base_link: {child_name} in robot.yaml"
            )
        root.remove(joint)
    for link in world:
        root.remove(link)
    return True


@dataclass(frozen=True)
class PreparedUrdf:
    path: Path  # the file to hand to Drake (the user's own when nothing needed changing)
    changes: tuple[str, ...]  # what was done, one phrase each


def prepare_urdf(
    urdf_path: Path,
    yaml_path: Path,
    base_link: str,
    tcp_frame: str,
    search: list[Path],
    tool: ToolMount | None,
) -> PreparedUrdf:
    """See the module doc. Cached: the same inputs give the same file without rework."""
    where = str(urdf_path)
    source = urdf_path.read_bytes()
    try:
        root = ET.fromstring(source)
    except ET.ParseError as exc:
        raise ConfigError(f"{where}: not valid XML ({exc})") from None
    if root.tag != "robot":
        raise ConfigError(f"{where}: top-level element must be <robot>, got <{root.tag}>")
    changes: list[str] = []
    if _drop_world(root, base_link, where):
        changes.append("world link dropped (the cell config places the base)")
    changes += mend_transmissions(root)
    converted, resolved = 0, 0
    for el in root.iter():
        for mesh in el.findall("geometry/mesh"):
            uri = mesh.get("filename", "")
            owner = f"{where}: link '{_owner_name(root, el)}' {el.tag}"
            path = resolve_uri(uri, urdf_path.parent, search, owner)
            resolved += uri.startswith(("package://", "file://"))
            if path.suffix.lower() not in DRAKE_MESHES:
                path = _convert_mesh(path, owner)
                converted += 1
            mesh.set("filename", str(path))
    if resolved:
        changes.append(f"{resolved} package:// / file:// URIs resolved")
    if converted:
        changes.append(f"{converted} meshes converted to OBJ")
    if tool is not None:
        _add_tool(root, tool, tcp_frame, str(yaml_path))
        changes.append(f"gun '{tool.link}' mounted on '{tool.flange}'")
    for change in changes:
        if change.startswith("transmission"):  # a mistake in the user's file: say so
            warnings.warn(f"{urdf_path.name}: {change}", UrdfNote, stacklevel=2)
    if not changes:
        return PreparedUrdf(urdf_path, ())
    # as many lines before <robot> as the user's file has: Drake's warnings then give the
    # line numbers of the user's file (as long as no element spans a different count)
    lead = source[: max(source.find(b"<robot"), 0)].count(b"\n")
    text = '<?xml version="1.0"?>' + "\n" * max(1, lead) + ET.tostring(root, encoding="unicode")
    key = hashlib.sha256(json.dumps([_PREPARE_VERSION, str(urdf_path), text]).encode()).hexdigest()[
        :20
    ]
    out = cache_dir() / "urdf" / key / urdf_path.name
    if not out.is_file():
        write_text_atomic(out, text + "\n")
    return PreparedUrdf(out, tuple(changes))


#: URDF joint types Drake can put an actuator on
_ACTUABLE = {"revolute", "continuous", "prismatic"}


def mend_transmissions(root: ET.Element) -> list[str]:
    """Drop or rename, in place, the ``<transmission>`` blocks Drake would refuse (see the
    module doc); one phrase per change, naming the transmission and what was done."""
    joints = {j.get("name"): j.get("type") for j in root.findall("joint")}
    driven: dict[str, str] = {}  # joint -> transmission
    actuators: dict[str, str] = {}  # actuator -> transmission
    changes = []
    for t in root.findall("transmission"):
        name = t.get("name") or "(unnamed)"
        joint_el = t.find("joint")
        joint = (joint_el.get("name") or "") if joint_el is not None else ""
        actuator = t.find("actuator")
        kind = _simple_or_other(t)
        why = None
        if kind is None:
            why = "has no <type>"
        elif not joint:
            why = "names no joint"
        elif joint not in joints:
            why = f"drives joint '{joint}', which the URDF does not have"
        elif joints[joint] not in _ACTUABLE:
            why = f"drives joint '{joint}', which is {joints[joint]}"
        elif joint in driven:
            why = f"drives joint '{joint}' again ('{driven[joint]}' does)"
        elif actuator is None:
            why = "has no actuator"
        if why is not None:
            root.remove(t)
            changes.append(f"transmission '{name}' {why}: dropped (the planner needs none)")
            continue
        if kind != "simple":
            continue  # Drake ignores it (and says so)
        driven[joint] = name
        act = actuator.get("name") or ""
        if not act or act in actuators:
            new = f"{joint}_motor"
            k = 2
            while new in actuators or new in {a.get("name") for a in root.iter("actuator")}:
                new, k = f"{joint}_motor_{k}", k + 1
            actuator.set("name", new)
            was = (
                f"names actuator '{act}', as '{actuators[act]}' does"
                if act
                else "names no actuator"
            )
            changes.append(f"transmission '{name}' {was}: renamed '{new}'")
            act = new
        actuators[act] = name
    return changes


def _simple_or_other(t: ET.Element) -> str | None:
    """ "simple" for a SimpleTransmission (element or old-style attribute), "other" for
    another type, None without a type."""
    kind = (t.findtext("type") or t.get("type") or "").strip()
    if not kind:
        return None
    return "simple" if kind.rsplit("/", 1)[-1] == "SimpleTransmission" else "other"


def _owner_name(root: ET.Element, element: ET.Element) -> str:
    for link in root.iter("link"):
        if element in list(link):
            return link.get("name", "?")
    return "?"
