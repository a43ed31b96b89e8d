"""The transports the virtual cell serves: its CAN bus on loopback only, and the bus as the
stack reaches a running virtual cell (an ephemeral port, asked on the control port)."""

from __future__ import annotations

from drivers.canopen402.options import LOOPBACK_BUS_HINT
from stack.errors import ConfigError, SprayStackError


def check_served_bus(cfg) -> None:
    """Refuse a CAN bus the virtual cell cannot serve to another process of this machine
    only (one-line ConfigError naming the key)."""
    from drivers.canopen402.loopback import serve_address

    bus = cfg.virtual_hardware().arm.bus
    if bus.interface == "remote":
        try:
            _, port = serve_address(str(bus.channel))
        except ValueError as exc:
            raise ConfigError(f"virtual_cell.replaces.arm.bus.channel: {exc}") from None
        if port == 0 and cfg.virtual_cell.control_port == 0:
            raise ConfigError(
                "virtual_cell.control_port: 0 (ephemeral) with an ephemeral CAN port: name a "
                "control port, where the stack asks the virtual cell for its CAN port"
            )
    elif not (  # udp_multicast: with allow_off_host only (BusOptions); a Linux vcan
        bus.interface == "udp_multicast"
        or (bus.interface == "socketcan" and str(bus.channel).startswith("vcan"))
    ):
        raise ConfigError(
            f"virtual_cell.replaces.arm.bus: {bus.interface}:{bus.channel} is not a bus the "
            f"virtual cell serves to another process on this machine; name its loopback bus "
            f"{LOOPBACK_BUS_HINT}"
        )


def served_hardware(cfg) -> dict:
    """The cell's devices as the stack reaches the running virtual cell: a CAN bus named with
    port 0 (ephemeral) gets the port the virtual cell reports on its control port; when none
    answers there the port stays 0 and opening the bus fails."""
    from drivers.canopen402.loopback import serve_address

    check_served_bus(cfg)
    hardware = cfg.virtual_hardware()
    bus = hardware.arm.bus
    if bus.interface != "remote" or serve_address(str(bus.channel))[1] != 0:
        return hardware.devices()
    from .control import request

    try:
        channel = request(cfg.virtual_cell.control_port, "endpoints", timeout_s=2.0)["can"]
        channel = channel["channel"]
    except (OSError, ValueError, KeyError, TypeError, SprayStackError):
        return hardware.devices()
    bus = {**bus.model_dump(mode="json"), "channel": channel}
    return cfg.virtual_hardware({"arm": {"bus": bus}}).devices()
