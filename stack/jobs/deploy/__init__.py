"""`spraystack deploy CELL.yaml STAGE`: what an integrator runs on the day a cell is
commissioned, and then in production.

Stages (docs/deploy.md): ``check`` (machine, network, devices, trajectory: a checklist),
``dry-run`` (the program on the virtual cell, compared with the plan), ``commission``
(reduced-speed move to the start, the program with the valve locked shut at speed overrides,
a valve test at a safe pose), ``run`` (production), ``serve`` (the production-line loop on
the PLC's start / done handshake). Every stage writes into the deployment directory and
updates its ``manifest.json``: versions, hashes of config / trajectory / URDF, the drives'
identities and firmware, the PLC's answers, and what each stage did.

``--virtual`` applies ``virtual_cell.replaces`` to ``hardware:`` (the transports of the
virtual cell); the stages are otherwise the same code path as on the real cell.

Modules: :mod:`.manifest` (the deployment, its manifest, versions, hashes), :mod:`.checks`
(the ``check`` checklist; the drivers' own rows through ``CommissioningChecks``),
:mod:`.session` (one live cell running programs one after another), :mod:`.stages` (the five
stages), :mod:`.outcome` (exit codes, a step's result). The motion programs (reduced-speed
move, speed override, valve test) are :mod:`stack.motion.programs`.
"""

from .checks import check
from .manifest import Deployment, package_versions, utc_now
from .outcome import Exit, StageFailed, StepResult
from .session import CellSession
from .stages import (
    stage_check,
    stage_commission,
    stage_dry_run,
    stage_run,
    stage_serve,
    start_virtual_cell,
)

__all__ = [
    "CellSession",
    "Deployment",
    "Exit",
    "StageFailed",
    "StepResult",
    "check",
    "package_versions",
    "stage_check",
    "stage_commission",
    "stage_dry_run",
    "stage_run",
    "stage_serve",
    "start_virtual_cell",
    "utc_now",
]
