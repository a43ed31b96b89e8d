"""`spraystack virtual-cell CELL.yaml`: the cell's drives, PLC and simulated arm in this
process, served on the transports ``virtual_cell.replaces`` names, until SIGINT / SIGTERM."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="cell YAML with hardware: and virtual_cell:")
    p.add_argument("--out", type=Path, default=Path("out/virtual_cell"), help="log directory")


def run(args: argparse.Namespace) -> int:
    from stack.cli.plan import load_cell
    from stack.jobs.outdir import check_output_directory
    from stack.jobs.virtual_cell.cell import VirtualCell

    cfg = load_cell(args.config)
    out = check_output_directory(args.out, "virtual-cell")  # never a user's own folder
    out.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(out / "virtual_cell.log", mode="w", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    logging.getLogger("canopen").setLevel(logging.WARNING)  # not every SDO transfer
    stop = threading.Event()
    received: list[str] = []

    def on_signal(signum, frame):
        received.append(signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    cell = VirtualCell(cfg, out)
    try:
        ep = cell.start()
        can, mb, ctl = ep.get("can"), ep.get("modbus"), ep["control"]
        if can is not None:
            nodes = ",".join(str(n) for n in can["nodes"])
            where = (
                "leaves this machine" if can["interface"] == "udp_multicast" else "loopback only"
            )
            bus = f"{can['interface']}:{can['channel']}"
            print(f"virtual-cell: CAN {bus} (drives, nodes {nodes}; {where})")
        if mb is not None:
            where = f"{mb['host']}:{mb['port']}"
            print(f"virtual-cell: Modbus TCP {where} (PLC, device {mb['device_id']})")
        print(f"virtual-cell: control {ctl['host']}:{ctl['port']} (JSON lines)")
        print(f"virtual-cell: log {out}/virtual_cell.log")
        print("virtual-cell: ready", flush=True)
        cell.run_until(stop)
    finally:
        cell.close()
        handler.flush()
    why = received[0] if received else "stop command"
    print(f"virtual-cell: stopped ({why}); film in {out}/film.npz", flush=True)
    sys.stdout.flush()
    return 0
