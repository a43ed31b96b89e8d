"""The checklist of ``deploy check``: the machine, each driver's transport before connecting,
the program, then each driver's devices configured and left disabled. Nothing is enabled
and nothing moves. The rows of a transport or a device come from its driver
(``CommissioningChecks``), so this job names none."""

from __future__ import annotations

import sys

from stack.errors import ConfigError, MeshError, SprayStackError
from stack.hal.checks import CheckContext, CheckItem
from stack.hal.interfaces import ROLES, DriverContext
from stack.hal.protocols import CommissioningChecks
from stack.hal.registry import build_cell, driver_class

from .manifest import Deployment, package_versions, required_packages


def check(dep: Deployment, plan_if_missing: bool = True) -> tuple[list[CheckItem], dict]:
    """Every check in order; returns the rows and the device facts for the manifest. A config
    error (a joint without a drive, a driver that does not serve its role) is raised as a
    ConfigError before anything is connected."""
    devices = dep.devices()
    context = dep.check_context()
    build_cell(devices, _driver_context(dep, None)).close()  # config errors first, exit 2
    items = machine_items(dep)
    items += transport_items(devices, context)
    traj, item = program_item(dep, plan_if_missing)
    items.append(item)
    facts: dict = {}
    items += device_items(dep, devices, traj, context, facts)
    return items, facts


# ---------------------------------------------------------------------- the machine
def machine_items(dep: Deployment) -> list[CheckItem]:
    versions = package_versions()
    items = [CheckItem("machine", "Python", sys.version_info >= (3, 11), versions["python"],
                       "install Python 3.11 or newer")]  # fmt: skip
    needed = [name for name, required in required_packages() if required]
    missing = [name for name in needed if versions.get(name) is None]
    found = ", ".join(f"{k} {v}" for k, v in versions.items() if k != "python" and v)
    items.append(CheckItem("machine", "packages", not missing,
                           found if not missing else f"missing {', '.join(missing)}",
                           "pip install spray-stack"))  # fmt: skip
    items.append(_realtime_item(dep.opts.realtime_scheduling == "required"))
    try:
        dep.directory.mkdir(parents=True, exist_ok=True)
        probe = dep.directory / ".write-test"
        probe.write_text("ok")
        probe.unlink()
        items.append(CheckItem("machine", "deployment directory", True,
                               f"{dep.directory} writable"))  # fmt: skip
    except OSError as exc:
        items.append(CheckItem("machine", "deployment directory", False, str(exc),
                               "choose a writable --dir"))  # fmt: skip
    return items


def _realtime_item(required: bool) -> CheckItem:
    from stack.hal.executor import _raise_priority, _restore_priority

    name = "real-time scheduling"
    previous = _raise_priority()
    if previous is not None:
        _restore_priority(previous)
        return CheckItem("machine", name, True, "SCHED_FIFO available")
    try:
        import resource

        rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    except (ImportError, AttributeError, OSError):
        rtprio = None
    why = f"SCHED_FIFO refused (RLIMIT_RTPRIO {rtprio})"
    if not required:
        return CheckItem("machine", name, True, f"{why}; optional in this config")
    return CheckItem("machine", name, False, why,
                     "run on a PREEMPT_RT kernel and allow it: "
                     "/etc/security/limits.d/99-spraystack.conf '@spraystack - rtprio 80' "
                     "(or setcap cap_sys_nice=ep on the interpreter)")  # fmt: skip


# ---------------------------------------------------------------------- transports
def transport_items(devices: dict, context: CheckContext) -> list[CheckItem]:
    """Each distinct device's transport, as its driver checks it before connecting."""
    items: list[CheckItem] = []
    seen: list = []
    for role in ROLES:
        entry = devices[role]
        if any(entry == other for other in seen):  # one PLC serving valve and I/O
            continue
        seen.append(entry)
        cls = driver_class(entry.driver, f"hardware.{role}.driver")
        if issubclass(cls, CommissioningChecks):
            items += cls.transport_checks(entry, context)
    return items


# ---------------------------------------------------------------------- the program
def program_item(dep: Deployment, plan_if_missing: bool = True):
    """``(trajectory or None, row)``: the program found, or planned into ``<dir>/plan`` when
    missing or planned for another config. A config the planner refuses as such (ConfigError,
    MeshError) is raised, not a row."""
    try:
        stale = None
        if dep.trajectory is None and dep.trajectory_path.is_file():
            try:
                dep.load_trajectory()
            except SprayStackError as exc:  # our own plan, for an earlier config: plan again
                stale = str(exc).splitlines()[0]
        missing = stale or not dep.trajectory_path.is_file()
        if missing and plan_if_missing and dep.trajectory is None:
            from stack.jobs.plan import plan_cell, write_plan_outputs

            plan = plan_cell(dep.cfg)
            (dep.directory / "plan").mkdir(parents=True, exist_ok=True)
            write_plan_outputs(plan, dep.directory / "plan")
            how = "planned now" + (" (the earlier plan was for another config)" if stale else "")
        else:
            how = "found"
        traj = dep.load_trajectory()
    except (ConfigError, MeshError):
        raise
    except SprayStackError as exc:
        return None, CheckItem("program", "trajectory", False, str(exc).splitlines()[0],
                               f"re-plan: spraystack plan {dep.config_label} --out "
                               f"{dep.directory / 'plan'}")  # fmt: skip
    return traj, CheckItem("program", "trajectory", True,
                           f"{how}: {dep.trajectory_path} ({traj.duration_s:.1f} s, "
                           f"{len(traj.valve_events) // 2} strokes) for {traj.robot.name} in "
                           f"cell {traj.cell.get('name')}")  # fmt: skip


# ---------------------------------------------------------------------- the devices
def _driver_context(dep: Deployment, traj) -> DriverContext:
    return DriverContext(
        robot=dep.robot(),
        control_period_s=(
            traj.control_period_s if traj is not None else dep.cfg.planner.timing.control_period_s
        ),
        base_pose=dep.base_pose(),
        cell_id=dep.cell_id(),
        initial_q=None if traj is None else traj.q[0],
        log_dir=None,
        simulated_time=False,
        replay=False,
    )


def device_items(
    dep: Deployment, devices: dict, traj, context: CheckContext, facts: dict
) -> list[CheckItem]:
    """Each driver configured and checked by itself (nothing enabled); what it read goes
    into ``facts``. A driver without its own checks is configured, and a ✗ if it refuses."""
    items: list[CheckItem] = []
    cell = build_cell(devices, _driver_context(dep, traj))
    try:
        for driver in cell.drivers:
            if isinstance(driver, CommissioningChecks):
                items += driver.commissioning_checks(context)
                facts.update(driver.manifest_entries())
                continue
            r = driver.configure()
            if not r:
                items.append(CheckItem("devices", f"{driver.name} answer", False, r.error,
                                       "see the driver's documentation (docs/hal.md)"))  # fmt: skip
    finally:
        cell.close()
    return items
