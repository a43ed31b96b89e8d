"""A CAN bus that other processes of this machine reach, and nothing beyond it.

The process that plays the devices (the virtual cell, ``python -m drivers.sim_cia402
--serve``) hosts python-can-remote's server (a websocket bridge onto a python-can bus) on a
python-can ``virtual`` channel of its own, bound to a loopback address: its simulated drives
attach to that channel in-process, and the stack in another process connects with
python-can's ``remote`` interface, ``{interface: remote, channel: ws://127.0.0.1:PORT/}``. Each
server has its own TCP port (ephemeral unless one is named) and a listening port is
exclusive, so two virtual cells on one machine never share frames, and no frame leaves the
machine (python-can's ``udp_multicast`` sends every frame to a multicast group on the
default network interface)."""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import os
import queue
import socketserver
import threading
import time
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

    realtime = False

    def server_bind(self) -> None:
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = self.server_address[:2]

    def process_request_thread(self, request, client_address) -> None:
        if self.realtime:  # below the stack's control loop (50), like a drive's processor
            with contextlib.suppress(AttributeError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
        super().process_request_thread(request, client_address)


class _Handoff:
    """Stands in for a python-can virtual bus's receive queue: a frame put on it goes to
    ``on_frame`` at once, in the sending thread. ``on_frame`` raising ``queue.Full`` makes
    the sender's ``send`` fail (python-can's virtual bus: "could not send message to one or
    more recipients"), as a controller that cannot transmit."""

    def __init__(self, on_frame):
        self.on_frame = on_frame

    def put(self, msg, block=True, timeout=None) -> None:
        self.on_frame(msg)

    def get(self, block=True, timeout=None):  # nothing is ever queued: recv() finds nothing
        if block:
            time.sleep(0.1 if timeout is None else timeout)
        raise queue.Empty


def attach(channel, on_frame) -> can.BusABC:
    """An in-process python-can ``virtual`` bus on ``channel`` whose received frames go to
    ``on_frame(msg)`` in the thread that sent them (another in-process bus's, or a loopback
    client's connection thread), not to a queue that a thread of the device's would wait on:
    one thread hop per frame less, which on a busy host is most of the latency, and in a
    lock-step run every answer is on the bus before the sender's ``send`` returns. python-can's
    virtual bus keeps one receive queue per bus in its channel's list; the handoff takes this
    bus's place there."""
    from can.interfaces import virtual

    bus = can.Bus(interface="virtual", channel=channel)
    handoff = _Handoff(on_frame)
    with virtual.channels_lock:
        bus.channel[bus.channel.index(bus.queue)] = handoff
        bus.queue = handoff
    return bus


class LoopbackCanServer:
    """A CAN bus served on ``ws://HOST:PORT/`` (loopback only) for other processes; this
    process's devices attach with :meth:`attach` (or open :meth:`bus`). ``port`` 0: an
    ephemeral port (see :attr:`url`). ``realtime``: the clients' connection threads run
    under SCHED_FIFO where the OS allows it (they carry the devices' work, see attach)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, realtime: bool = False):
        host, _ = serve_address(f"ws://{host}:{port}/")
        self.channel = f"loopback-can-{os.getpid()}-{next(_channels)}"
        self._server = _RemoteServer(host, port, interface="virtual", channel=self.channel)
        self._server.realtime = realtime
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

    def attach(self, on_frame) -> can.BusABC:
        """An in-process bus on the served channel whose frames go to ``on_frame`` in the
        sender's thread (:func:`attach`)."""
        return attach(self.channel, on_frame)

    def close(self) -> None:
        """Stop listening and end every client's connection (they see the bus closed)."""
        self._server.shutdown()
        self._server.server_close()
        for client in list(self._server.clients):
            client.running = False
            with contextlib.suppress(Exception):
                client.terminate(ConnectionAbortedError("the bus server stopped"))
        self._thread.join(2.0)


def shutdown_bus(bus: can.BusABC, timeout_s: float = 1.0) -> None:
    """``bus.shutdown()``, bounded and quiet for a ``remote`` bus: python-can-remote's own
    waits without end for the server's goodbye and raises when the server is already gone
    (a killed virtual cell), which must not stop the stack's safe end."""
    from can_remote.client import RemoteBus
    from can_remote.websocket import WebsocketClosed

    if not isinstance(bus, RemoteBus):
        bus.shutdown()
        return
    if bus._is_shutdown:
        return
    protocol = bus.remote_protocol
    deadline = time.monotonic() + timeout_s
    try:
        protocol.close()  # the websocket's closing handshake
        while (left := deadline - time.monotonic()) > 0:
            protocol.recv(left)  # frames still in flight, then the server's close
    except (WebsocketClosed, OSError, ValueError, can.CanError):
        pass  # the link is gone already (closed by the server: its socket is -1)
    with contextlib.suppress(OSError):
        bus.socket.close()
    can.BusABC.shutdown(bus)
