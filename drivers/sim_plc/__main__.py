"""``python -m drivers.sim_plc``: the simulated PLC alone, as another process (or machine)
would see a real one.

Prints one JSON line with the endpoint (``{"host", "port", "device_id"}``) once it listens,
serves until SIGINT / SIGTERM (or end of stdin with ``--until-stdin-closes``), then prints one
JSON line with what the PLC did (watchdog trips, program starts / ends, fault code, the
number of command writes) and, with ``--received FILE``, writes every command write it got
(JSON lines).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

from stack.hal.faults import FaultSpec
from stack.io import write_text_atomic

from . import MapError, PlcMap, SimPlcOptions, Simulator

DEFAULT_MAP = Path(__file__).resolve().parents[1] / "modbus_plc" / "default_map.yaml"


def _fault(text: str) -> FaultSpec:
    kind, _, at = text.partition("@")
    return FaultSpec(kind=kind, at_s=float(at or 0.0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m drivers.sim_plc", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--map", type=Path, default=DEFAULT_MAP,
                    help="register map YAML, or a cell file (its hardware.valve.register_map); "
                         "default: the contract's default map (docs/plc.md)")  # fmt: skip
    ap.add_argument("--host", default="127.0.0.1", help="loopback address to listen on")
    ap.add_argument("--port", type=int, default=0, help="TCP port (0: an ephemeral one)")
    ap.add_argument("--device-id", type=int, default=1)
    ap.add_argument("--period-s", type=float, default=0.004, help="the cell's control period")
    ap.add_argument("--watchdog-s", type=float, default=None,
                    help="heartbeat watchdog (default: 3 periods, at least 20 ms)")  # fmt: skip
    ap.add_argument("--open-delay-s", type=float, default=0.06, help="valve opening delay")
    ap.add_argument("--close-delay-s", type=float, default=0.04, help="valve closing delay")
    ap.add_argument("--fault", action="append", default=[], metavar="KIND[@AT_S]",
                    help="stage a fault AT_S after the program starts (repeatable)")  # fmt: skip
    ap.add_argument("--received", type=Path, help="write every command write here (JSON lines)")
    ap.add_argument("--realtime-priority", action="store_true",
                    help="SCHED_FIFO where the OS allows it: the PLC as the machine of its "
                         "own it stands for, not starved by this host's other work")  # fmt: skip
    ap.add_argument("--until-stdin-closes", action="store_true",
                    help="also stop at the end of stdin (the parent went away)")  # fmt: skip
    args = ap.parse_args(argv)
    try:
        plc_map = PlcMap.load(args.map)
        settings = SimPlcOptions(
            watchdog_s=args.watchdog_s,
            valve_open_delay_s=args.open_delay_s,
            valve_close_delay_s=args.close_delay_s,
            faults=[_fault(f) for f in args.fault],
        )
    except (MapError, ValueError) as exc:
        print(f"python -m drivers.sim_plc: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    device = {
        "host": args.host,
        "port": args.port,
        "device_id": args.device_id,
        "register_map": plc_map.to_dict(),
    }
    context = SimpleNamespace(robot=None, control_period_s=args.period_s, clock="host", faults=[])
    if args.realtime_priority:
        try:  # threads started later (the server's) inherit it
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
        except (AttributeError, OSError) as exc:
            print(f"python -m drivers.sim_plc: no real-time priority: {exc}", file=sys.stderr)
    try:
        plc = Simulator.create(device, settings, context)
        endpoint = plc.start()
    except (ValueError, RuntimeError) as exc:
        print(f"python -m drivers.sim_plc: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    print(json.dumps(endpoint["modbus"]), flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    if args.until_stdin_closes:
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    try:
        while not done.wait(0.2):
            pass
    finally:
        plc.close()
    report = plc.report()
    report["command_writes"] = len(plc.received())
    if args.received is not None:
        write_text_atomic(args.received, "".join(json.dumps(e) + "\n" for e in plc.received()))
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
