"""The deployment: one cell config, its target (the real cell or the virtual cell's
transports), its directory and the ``manifest.json`` every stage updates (versions, hashes of
config / trajectory / URDF, the hardware used, what the devices answered, each stage's
outcome)."""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

from stack.errors import ConfigError, SprayStackError
from stack.hal.checks import CheckContext
from stack.io import write_json_atomic
from stack.scenario import Scenario
from stack.scenario.sections import DeployOptions

from .outcome import Exit, StageFailed

DISTRIBUTION = "spray-stack"
#: recorded even when spray-stack's own metadata is not installed (a bare checkout)
CORE_PACKAGES = ("numpy", "scipy", "drake", "toppra", "trimesh", "pydantic")


def sha256(path: Path) -> str | None:
    p = Path(path)
    if not p.is_file():
        return None
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def required_packages() -> list[tuple[str, bool]]:
    """``(distribution, needed)`` for every runtime requirement of spray-stack (the drivers'
    fieldbus libraries included); ``needed`` is False for a platform-conditional one."""
    try:
        reqs = importlib.metadata.requires(DISTRIBUTION) or []
    except importlib.metadata.PackageNotFoundError:
        return [(name, True) for name in CORE_PACKAGES]
    out = []
    for req in reqs:
        spec, _, marker = req.partition(";")
        if "extra" in marker:
            continue
        name = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", spec.strip())
        if name:
            out.append((name.group(0), not marker.strip()))
    return out


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def package_versions() -> dict[str, str | None]:
    """Python, every requirement of spray-stack and spray-stack itself (None: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    out.update({name: _version(name) for name, _ in required_packages()})
    out[DISTRIBUTION] = _version(DISTRIBUTION)
    return out


def utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


@dataclass
class Deployment:
    """One cell config, its target (real or virtual transports) and its deployment
    directory with the manifest. ``trajectory``: the program given by the user (``--trajectory``
    or ``deploy.trajectory``); None: the deployment's own plan."""

    config_path: Path
    cfg: Scenario
    virtual: bool = False
    directory: Path | None = None
    trajectory: Path | None = None
    opts: DeployOptions = field(init=False)

    def __post_init__(self) -> None:
        self.opts = self.cfg.deploy
        self.directory = Path(self.directory or self.opts.directory).resolve()
        if self.trajectory is None and self.opts.trajectory:
            self.trajectory = Path(self.opts.trajectory)
        if self.virtual and self.cfg.virtual_cell is None:
            raise ConfigError(
                "--virtual: the cell config has no virtual_cell: section (its transports)"
            )
        if self.cfg.is_shorthand:
            raise ConfigError("deploy: the cell config needs a hardware: section (a real cell)")

    def as_virtual(self) -> Deployment:
        """The same deployment on the virtual cell's transports."""
        if self.virtual:
            return self
        return Deployment(self.config_path, self.cfg, True, self.directory, self.trajectory)

    # ------------------------------------------------------------------ config facts
    def devices(self) -> dict:
        """``{role: driver options}`` as this deployment reaches them."""
        if self.virtual:
            from stack.jobs.virtual_cell.transports import served_hardware

            return served_hardware(self.cfg)  # an ephemeral CAN port: the cell's own
        return self.cfg.devices()

    @property
    def config_label(self) -> str:
        """The config path as a user would type it here: relative below the working
        directory, else absolute."""
        try:
            rel = os.path.relpath(self.config_path)
        except ValueError:  # another drive (Windows)
            return str(self.config_path)
        return str(self.config_path) if rel.startswith("..") else rel

    def check_context(self) -> CheckContext:
        """What the drivers' commissioning checks are told."""
        label = self.config_label
        return CheckContext(
            virtual=self.virtual,
            virtual_cell_command=f"spraystack virtual-cell {label}",
            round_trip_max_ms=self.opts.rtt_max_ms,
            line_handshake=self.opts.serve,
        )

    @property
    def trajectory_path(self) -> Path:
        return self.trajectory or self.directory / "plan" / "trajectory.npz"

    def robot(self):
        from stack.motion.robot import load_robot_description

        return load_robot_description(self.cfg.robot.robot_yaml())

    def cell_id(self) -> dict:
        return self.cfg.identity()

    def base_pose(self) -> dict:
        return self.cfg.robot.base_pose.as_dict()

    def load_trajectory(self):
        from stack.motion.trajectory import load_trajectory

        return load_trajectory(self.trajectory_path, robot=self.robot(), cell=self.cell_id())

    def program(self):
        """The program a stage runs: a user's trajectory that does not fit is refused like a
        bad argument (exit 2); the deployment's own plan missing or stale: not ready (3)."""
        try:
            return self.load_trajectory()
        except SprayStackError as exc:
            if self.trajectory is not None:
                raise StageFailed(Exit.REFUSED, str(exc).splitlines()[0]) from None
            raise StageFailed(
                Exit.NOT_READY, f"{exc} (run `deploy check` first: it plans)"
            ) from None

    # ------------------------------------------------------------------ manifest
    @property
    def manifest_path(self) -> Path:
        return self.directory / "manifest.json"

    def manifest(self) -> dict:
        if self.manifest_path.is_file():
            try:
                return json.loads(self.manifest_path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                pass
        return {"stages": {}, "history": []}

    def record(self, stage: str, entry: dict, devices: dict | None = None) -> dict:
        """Merge one stage's outcome into the manifest (atomic write)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        m = self.manifest()
        desc = self.robot()
        m.update(
            {
                "cell": self.cell_id(),
                "target": "virtual cell" if self.virtual else "real cell",
                "config": {"path": str(self.config_path), "sha256": sha256(self.config_path)},
                "trajectory": {
                    "path": str(self.trajectory_path),
                    "sha256": sha256(self.trajectory_path),
                },
                "urdf": {"path": str(desc.urdf_path), "sha256": sha256(desc.urdf_path)},
                "hardware": {role: d.model_dump(mode="json") for role, d in self.devices().items()},
                "versions": package_versions(),
                "host": {"hostname": socket.gethostname(), "platform": platform.platform()},
            }
        )
        if devices:
            m["devices"] = devices
        m.setdefault("stages", {})[stage] = entry
        m.setdefault("history", []).append(
            {"stage": stage, "at": entry.get("finished_utc"), "exit_code": entry.get("exit_code")}
        )
        write_json_atomic(self.manifest_path, m)
        return m

    def update_stage(self, stage: str, **changes) -> None:
        """Amend the manifest's entry of a stage already recorded."""
        m = self.manifest()
        m["stages"][stage].update(changes)
        write_json_atomic(self.manifest_path, m)

    def stage_dir(self, stage: str) -> Path:
        """``<deployment>/<stage>``; an earlier one of the same stage moves to
        ``<stage>.<n>``."""
        out = self.directory / stage
        if out.exists():
            n = 1
            while (self.directory / f"{stage}.{n}").exists():
                n += 1
            out.rename(self.directory / f"{stage}.{n}")
        out.mkdir(parents=True)
        return out
