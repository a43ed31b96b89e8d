"""``python -m drivers.sim_cia402``: simulated CiA 402 drives in a process of their own, on
the wall clock, until SIGTERM / Ctrl-C.

``--serve HOST:PORT`` hosts the bus here on loopback (python-can-remote on a ``virtual``
channel the drives attach to; port 0: ephemeral): a master in another process connects with
``{interface: remote, channel: URL}``, URL printed and written to ``--ready-file``. Else the
drives attach to the bus ``--interface`` / ``--channel`` name, as python-can opens it.

Each node is a joint ``node_<id>`` moving its own follower (positions in encoder counts);
``--settings`` gives the drives' own settings as JSON (drivers.sim_cia402.options:
``missing``, ``identity``, ``refuse``, ``fixed_mapping``, ``lag_s``, ``faults``).
"""

from __future__ import annotations

import argparse
import signal
import threading
from types import SimpleNamespace

from pydantic import ValidationError

from stack.io import write_json_atomic


def _drives_entry(args, bus: dict):
    """The arm as a ``hardware.arm`` entry would name it: the bus and, per node, a joint
    with one count per count (positions and velocities stay in counts)."""
    from drivers.canbus import BusOptions

    nodes = [int(n) for n in args.nodes.split(",")]
    one = SimpleNamespace(counts_per_rev=1, gear_ratio=6.283185307179586, sign=1, zero_counts=0)
    joints = {f"node_{n}": SimpleNamespace(node_id=n, **vars(one)) for n in nodes}
    return SimpleNamespace(bus=BusOptions.model_validate(bus), joints=joints), nodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivers.sim_cia402", description="simulated CiA 402 drives on a CAN bus"
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--serve",
        metavar="HOST:PORT",
        help="serve the bus on this loopback address (port 0: ephemeral), e.g. 127.0.0.1:0",
    )
    where.add_argument("--interface", help="attach to a python-can interface (with --channel)")
    parser.add_argument("--channel")
    parser.add_argument("--bitrate", type=int, default=1_000_000)
    parser.add_argument("--port", type=int, help="the interface's port option, if it has one")
    parser.add_argument(
        "--allow-off-host", action="store_true", help="allow udp_multicast (leaves the machine)"
    )
    parser.add_argument("--nodes", required=True, help="comma-separated node ids")
    parser.add_argument("--positions", help="comma-separated start positions (counts)")
    parser.add_argument("--settings", default="{}", help="the drives' own settings, JSON")
    parser.add_argument("--ready-file", help="written once the bus is open: its bus options")
    parser.add_argument("--realtime", action="store_true", help="SCHED_FIFO where allowed")
    args = parser.parse_args(argv)

    from drivers.canbus.loopback import serve_address
    from stack.hal.simulated import SimulationContext
    from stack.scenario.errors import describe

    from . import Simulator
    from .options import SimCia402Options

    if args.serve:
        try:
            host, port = serve_address(f"ws://{args.serve}/")
        except ValueError as exc:
            parser.error(str(exc))
        bus = {"interface": "remote", "channel": f"ws://{host}:{port}/", "bitrate": args.bitrate}
    else:
        bus = {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate,
               "allow_off_host": args.allow_off_host}  # fmt: skip
        if args.port:
            bus["port"] = args.port
    try:
        settings = SimCia402Options.model_validate_json(args.settings)
    except ValidationError as exc:
        parser.error(f"--settings: {describe(exc, SimCia402Options)}")
    settings = settings.model_copy(update={"motion": "follower"})  # no plant out here
    try:
        device, nodes = _drives_entry(args, bus)
    except ValidationError as exc:
        parser.error(exc.errors()[0]["msg"].removeprefix("Value error, "))
    start = [float(c) for c in args.positions.split(",")] if args.positions else [0.0] * len(nodes)
    if len(start) != len(nodes):
        parser.error(f"--positions: {len(start)} values for {len(nodes)} nodes")
    robot = SimpleNamespace(joint_names=tuple(device.joints))
    context = SimulationContext(robot=robot, clock="host", realtime=args.realtime,
                                initial_q=start)  # fmt: skip
    try:
        drives = Simulator.create(device, settings, context)
        served = drives.start()["can"]
    except (ValueError, OSError) as exc:
        parser.error(str(exc).splitlines()[0])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    nodes_text = ",".join(str(n) for n in served["nodes"])
    print(
        f"sim_cia402: nodes {nodes_text} on {served['interface']}:{served['channel']}", flush=True
    )
    if args.ready_file:
        write_json_atomic(args.ready_file, {k: v for k, v in served.items() if k != "nodes"})
    try:
        while not stop.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass
    drives.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
