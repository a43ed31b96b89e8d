"""The virtual cell's control port: one JSON object per line on TCP 127.0.0.1, one JSON
reply per line (``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``).

Commands (``{"cmd": NAME, ...}``):

``status``                              drives, PLC, line, film so far
``endpoints``                           where it serves (as in virtual_cell.json)
``fault`` ``kind`` [``joint``, ``emcy_code``]   inject now (kinds: stack.hal.faults.FaultKind)
``clear`` ``kind`` [``joint``]           release an E-stop, close the door, restore pressure,
                                        a drive's heartbeat
``line`` [``part_present``, ``cycle_start``, ``operator_reset``]   set the line's inputs
``film`` [``path``]                     write the film laid so far (npz) and return figures
``film_reset``                          zero the film (a new part)
``replay``                              write replay.html (when ``virtual_cell.replay``)
``stop``                                end the process as SIGTERM does
"""

from __future__ import annotations

import json
import socket
import socketserver
import threading

from stack.errors import SprayStackError
from stack.hal.faults import FaultSpec


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        for line in self.rfile:
            if not line.strip():
                continue
            try:
                reply = {"ok": True, **self.server.cell_control.dispatch(json.loads(line))}
            except (SprayStackError, ValueError, KeyError, TypeError) as exc:
                reply = {"ok": False, "error": str(exc).splitlines()[0]}
            self.wfile.write((json.dumps(reply) + "\n").encode())


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True


class ControlServer:
    def __init__(self, cell, port: int = 0):
        self.cell = cell
        self.port = port
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> int:
        self._server = _Server(("127.0.0.1", self.port), _Handler)
        self._server.cell_control = self
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="virtual-cell-control", daemon=True
        )
        self._thread.start()
        self.port = self._server.server_address[1]
        return self.port

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def dispatch(self, msg: dict) -> dict:
        cell = self.cell
        cmd = msg.get("cmd")
        if cmd == "status":
            return cell.status()
        if cmd == "endpoints":
            return dict(cell.endpoints)
        if cmd == "fault":
            fault = FaultSpec.model_validate({k: v for k, v in msg.items() if k != "cmd"})
            return {"injected": cell.inject(fault)}
        if cmd == "clear":
            return {"cleared": cell.clear(str(msg["kind"]), msg.get("joint"))}
        if cmd == "line":
            for key in ("part_present", "cycle_start", "operator_reset"):
                if key in msg:
                    setattr(cell.line, key, bool(msg[key]))
            cell.event("line", **{k: v for k, v in msg.items() if k != "cmd"})
            return {"line": cell.status()["line"]}
        if cmd == "film":
            return cell.film(msg.get("path"))
        if cmd == "film_reset":
            cell.reset_film()
            return {}
        if cmd == "replay":
            return {"replay": cell.replay()}
        if cmd == "stop":
            cell.stop()
            return {}
        raise ValueError(f"unknown command {cmd!r} (status, fault, clear, line, film, stop, ...)")


def request(port: int, cmd: str, timeout_s: float = 5.0, **params) -> dict:
    """Send one command to the virtual cell on 127.0.0.1:``port``; its reply (raises
    ``OSError`` when nothing listens, ``SprayStackError`` for a refused command)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
        s.sendall((json.dumps({"cmd": cmd, **params}) + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    reply = json.loads(buf)
    if not reply.pop("ok", False):
        raise SprayStackError(f"virtual cell: {reply.get('error')}")
    return reply
