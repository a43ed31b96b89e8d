"""The transports the virtual cell serves — every one reached from another process of this
machine only — and the cell's devices as the stack reaches a running virtual cell (a port it
took, asked on its control port). What a transport may be is each simulated device's own
rule (:class:`stack.hal.simulated.ServedDevice`); nothing here knows a driver."""

from __future__ import annotations

from stack.errors import ConfigError, SprayStackError
from stack.hal.interfaces import ROLES
from stack.hal.simulated import ServedDevice, simulator_for


def served_devices(cfg) -> dict:
    """``{role: (driver entry as served, simulator)}`` for every role of the cell; one-line
    ConfigError naming the key when a role's device cannot be served."""
    hardware = cfg.virtual_hardware()
    out = {}
    for role in ROLES:
        entry = getattr(hardware, role)
        simulator = simulator_for(entry.driver, f"virtual_cell: hardware.{role}")
        if not isinstance(simulator, ServedDevice):
            raise ConfigError(
                f"virtual_cell: the simulated device of hardware.{role} ({entry.driver!r}) "
                "cannot be served to another process"
            )
        try:
            simulator.check_served(entry)
        except ValueError as exc:
            raise ConfigError(f"virtual_cell.replaces.{role}.{exc}") from None
        out[role] = (entry, simulator)
    ephemeral = [r for r, (e, sim) in out.items() if sim.ephemeral(e)]
    if ephemeral and cfg.virtual_cell.control_port == 0:
        raise ConfigError(
            f"virtual_cell.control_port: 0 (ephemeral) with an ephemeral port for "
            f"{', '.join(ephemeral)}: name a control port, where the stack asks the virtual "
            "cell for its ports"
        )
    return out


def check_served(cfg) -> None:
    """Refuse a transport the virtual cell cannot serve (one-line ConfigError)."""
    served_devices(cfg)


def served_hardware(cfg) -> dict:
    """The cell's devices as the stack reaches the running virtual cell: a transport named
    with port 0 (ephemeral) gets the one the virtual cell reports on its control port; when
    none answers there the port stays 0 and opening it fails."""
    found = served_devices(cfg)
    ephemeral = {r: pair for r, pair in found.items() if pair[1].ephemeral(pair[0])}
    if not ephemeral:
        return cfg.virtual_hardware().devices()
    from .control import request

    try:
        endpoints = request(cfg.virtual_cell.control_port, "endpoints", timeout_s=2.0)
        served = {r: sim.served_entry(e, endpoints) for r, (e, sim) in ephemeral.items()}
    except (OSError, ValueError, KeyError, TypeError, SprayStackError):
        return cfg.virtual_hardware().devices()
    return cfg.virtual_hardware(served).devices()
