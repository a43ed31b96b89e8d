"""A CAN bus that other processes of this machine reach, and nothing beyond it.

The process that plays the devices (the virtual cell, ``simdrive --serve``) hosts
python-can-remote's server (a websocket bridge onto a python-can bus) on a python-can
``virtual`` channel of its own, bound to a loopback address: its simulated drives attach to
that channel in-process, and the stack in another process connects with python-can's
``remote`` interface, ``{interface: remote, channel: ws://127.0.0.1:PORT/}``. Each server
has its own TCP port (ephemeral unless one is named) and a listening port is exclusive, so
two virtual cells on one machine never share frames, and no frame leaves the machine
(python-can's ``udp_multicast`` sends every frame to a multicast group on the default
network interface).
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import os
import socketserver
import threading
from urllib.parse import urlsplit

import can
from can_remote.server import RemoteServer

_channels = itertools.count(1)


def is_loopback_host(host: str) -> bool:
    """``localhost`` or an IPv4 / IPv6 loopback literal (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve_address(channel: str) -> tuple[str, int]:
    """``(host, port)`` of a ``ws://HOST[:PORT]/`` channel for a server to listen on (port 0
    or none: ephemeral); ValueError unless HOST is an IPv4 loopback address or localhost."""
    url = urlsplit(channel if "://" in channel else f"ws://{channel}")
    if url.scheme != "ws":
        raise ValueError(f"{channel!r}: the loopback bus is served as ws://127.0.0.1:PORT/")
    try:
        host, port = url.hostname or "", url.port or 0
    except ValueError as exc:  # a port that is not a number
        raise ValueError(f"{channel!r}: {exc}") from None
    if not is_loopback_host(host) or ":" in host:
        raise ValueError(
            f"{channel!r}: a virtual bus is served on an IPv4 loopback address only "
            "(ws://127.0.0.1:PORT/), never on a network the plant can reach"
        )
    return ("127.0.0.1" if host == "localhost" else host), port


class _RemoteServer(RemoteServer):
    """python-can-remote's server without the reverse DNS lookup of its bind address that
    ``HTTPServer.server_bind`` makes."""

    def server_bind(self) -> None:
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = self.server_address[:2]


class LoopbackCanServer:
    """A CAN bus served on ``ws://HOST:PORT/`` (loopback only) for other processes; this
    process's devices open :meth:`bus`. ``port`` 0: an ephemeral port (see :attr:`url`)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        host, _ = serve_address(f"ws://{host}:{port}/")
        self.channel = f"loopback-can-{os.getpid()}-{next(_channels)}"
        self._server = _RemoteServer(host, port, interface="virtual", channel=self.channel)
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="loopback-can", daemon=True
        )
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/"

    def bus_options(self) -> dict:
        """What the stack's config names to reach this bus."""
        return {"interface": "remote", "channel": self.url}

    def bus(self) -> can.BusABC:
        """An in-process bus on the served channel (a simulated device's attachment)."""
        return can.Bus(interface="virtual", channel=self.channel)

    def close(self) -> None:
        """Stop listening and end every client's connection (they see the bus closed)."""
        self._server.shutdown()
        self._server.server_close()
        for client in list(self._server.clients):
            client.running = False
            with contextlib.suppress(Exception):
                client.terminate(ConnectionAbortedError("the bus server stopped"))
        self._thread.join(2.0)
