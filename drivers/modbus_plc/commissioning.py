"""What ``spraystack deploy`` asks of the cell PLC: the ``deploy check`` rows
(``CommissioningChecks``, stack/hal/protocols.py) — the PLC reachable before connecting,
then every mapped address read, the request round trip, the safety chain, door, paint
pressure, PLC ready and the line handshake — its answers for the deployment manifest, and the
line's start / done handshake of ``deploy serve`` (``LineHandshake``)."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np

from stack.hal.checks import CheckContext, CheckItem
from stack.hal.protocols import LineInputs

from .regmap import RegisterMap

#: the production line's signals (docs/deploy.md): optional in a map, needed by deploy serve
LINE_FEEDBACK = ("part_present", "cycle_start", "operator_reset")
LINE_COMMANDS = ("cycle_done", "result_code")


def line_signals_missing(register_map: RegisterMap) -> list[str]:
    """The line handshake's signals ``register_map`` does not map (empty: all mapped)."""
    fb, cmd = register_map.feedback_points(), register_map.command_points()
    return [n for n in LINE_FEEDBACK if n not in fb] + [n for n in LINE_COMMANDS if n not in cmd]


# ---------------------------------------------------------------------- before connecting
def transport_checks(options, context: CheckContext) -> list[CheckItem]:
    """The PLC's endpoint: a TCP connect (Modbus TCP / TLS), the serial port present (RTU)."""
    if options.transport == "rtu":
        port = options.serial.port
        there = Path(port).exists()
        fix = "plug in the RS-485 adapter; `ls /dev/serial/by-id` names it"
        detail = "present" if there else "no such device"
        return [CheckItem("machine", f"PLC serial {port}", there, detail, fix)]
    name = f"PLC {options.host}:{options.port} reachable"
    t0 = time.perf_counter()
    try:
        timeout = max(options.timeout_s, 1.0)
        with socket.create_connection((options.host, options.port), timeout=timeout):
            pass
    except OSError as exc:
        return [CheckItem("network", name, False, str(exc), _unreachable_fix(options, context))]
    ms = (time.perf_counter() - t0) * 1e3
    return [CheckItem("network", name, True, f"TCP connect {ms:.1f} ms")]


def _unreachable_fix(options, context: CheckContext) -> str:
    if context.virtual:
        return context.start_virtual_cell()
    return ("check the cable / switch, the PLC's IP address and that its Modbus TCP server is "
            f"enabled (ping, then nc -z {options.host} {options.port})")  # fmt: skip


# ---------------------------------------------------------------------- the PLC
def checks(be, context: CheckContext) -> list[CheckItem]:
    """Connect (every mapped address read once, the round trip measured, the heartbeat
    started; the valve stays shut), then the PLC's answers; ``be``: the unconfigured
    ModbusPlcBackend."""
    be.commissioning_facts = {}
    opts = be.options
    r = be.configure()
    if not r:
        fix = (context.start_virtual_cell() if context.virtual else "check the PLC's address, "
               "device id and that its program serves the register map")  # fmt: skip
        return [CheckItem("devices", "PLC answer", False, r.error, fix)]
    items = [CheckItem("devices", "PLC register map", True,
                       f"every mapped address answered ({len(opts.register_map.points())} "
                       "signals)")]  # fmt: skip
    rtt = np.asarray(be.configure_round_trip_s) * 1e3
    p50, p99 = (float(np.percentile(rtt, q)) for q in (50, 99)) if len(rtt) else (0.0, 0.0)
    limit = context.round_trip_max_ms
    items.append(CheckItem("network", "PLC round trip", p99 <= limit,
                           f"p50 {p50:.2f} ms, p99 {p99:.2f} ms over {len(rtt)} requests "
                           f"(limit {limit:g} ms)",
                           "a dedicated cell network, no switch between PC and PLC that "
                           "buffers"))  # fmt: skip
    time.sleep(max(0.1, 3 * be.period_s))  # a few exchanges: the heartbeat makes it ready
    values = dict(be.worker.snapshot.values)
    io = be.io.read()
    be.commissioning_facts = {"plc": {
        "endpoint": be.link.opt.endpoint(),
        "answers": {k: (bool(v) if isinstance(v, bool) else float(v)) for k, v in values.items()},
        "round_trip_ms": {"p50": p50, "p99": p99, "n": int(len(rtt))},
        "watchdog_s": be.watchdog_s,
    }}  # fmt: skip
    pressure = values.get("paint_pressure")
    ready = bool(values.get("plc_ready", False))
    items += [
        CheckItem("cell", "E-stop chain closed", not io.estop_pressed,
                  "closed" if not io.estop_pressed else "open (E-stop pressed?)",
                  "release every E-stop and reset the safety relay"),
        CheckItem("cell", "door closed", io.door_closed, "closed" if io.door_closed else "open",
                  "close the booth door"),
        CheckItem("cell", "paint pressure", io.paint_pressure_ok,
                  f"{pressure:.2f} (minimum {opts.paint_pressure_min})"
                  if pressure is not None else "not mapped",
                  "open the paint supply / check the pump"),
        CheckItem("cell", "PLC ready", ready,
                  f"plc_ready {ready}, fault code {int(values.get('fault_code', 0) or 0)}",
                  "the PLC program must see the heartbeat (docs/plc.md) and have no fault"),
        line_handshake_item(opts.register_map, context),
    ]  # fmt: skip
    return items


def line_handshake_item(register_map: RegisterMap, context: CheckContext) -> CheckItem:
    missing = line_signals_missing(register_map)
    if not missing:
        return CheckItem("cell", "line handshake mapped", True,
                         ", ".join(LINE_FEEDBACK + LINE_COMMANDS))  # fmt: skip
    if not context.line_handshake:
        lacks = ", ".join(missing)
        return CheckItem("cell", "line handshake", True,
                         f"not needed (deploy.serve: false); the map lacks {lacks}")  # fmt: skip
    return CheckItem("cell", "line handshake mapped", False,
                     f"register map lacks {', '.join(missing)} (deploy serve needs them)",
                     "add them to register_map (docs/deploy.md, the PLC contract)")  # fmt: skip


def manifest_entries(be) -> dict:
    """The PLC's answers, endpoint, round trip and watchdog, as the last check read them."""
    return dict(getattr(be, "commissioning_facts", {}))


# ---------------------------------------------------------------------- the line (serve)
def line_inputs(be) -> LineInputs:
    w = be.worker
    v = w.snapshot.values if w is not None else {}
    return LineInputs(*(bool(v.get(n, False)) for n in LINE_FEEDBACK))


def line_report(be, cycle_done: bool, result_code: int | None = None) -> None:
    w = be.worker
    if w is None:
        return
    if result_code is not None:
        w.set_command("result_code", int(result_code))
    w.set_command("cycle_done", bool(cycle_done))
