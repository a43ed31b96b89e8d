"""No test reaches beyond this machine: an audit hook (PEP 578) that refuses, and records,
every socket call and name lookup that could leave it.

Checked: ``socket.connect`` (``connect_ex`` too), ``socket.sendto``, ``socket.sendmsg`` and
``socket.bind`` by address; ``getaddrinfo`` / ``gethostbyname(_ex)`` / ``gethostbyaddr`` /
``getnameinfo`` by the name or address looked up (a DNS query leaves the machine). Local:
127.0.0.0/8, ::1 (also as ``::ffff:127.x.y.z``), the name ``localhost``, AF_UNIX and the other
families that stay in the kernel. Off-host: every other address, a wildcard bind (``''``,
``0.0.0.0``, ``::``: a server the network reaches), any other host name (not resolved here: the
lookup itself could leave), AF_PACKET, and AF_CAN on an interface other than ``vcan*`` (a
real bus wire).

The pytest process installs it from ``tests/conftest.py``; every Python process the tests
start gets it from ``sitecustomize.py`` beside this file (conftest puts this folder first on
``PYTHONPATH``). A refused call raises :class:`OffHostTraffic` (not an ``OSError``, so no
caller takes it for a network that is merely down) and appends one JSON line to the file
named by ``$SPRAYSTACK_NETGUARD_LOG``, which conftest reads after each test phase to fail
the test with the address and the process.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import sys

LOG_ENV = "SPRAYSTACK_NETGUARD_LOG"

_BY_ADDRESS = frozenset({"socket.connect", "socket.sendto", "socket.sendmsg", "socket.bind"})
_BY_NAME = frozenset(
    {"socket.getaddrinfo", "socket.gethostbyname", "socket.gethostbyname_ex",
     "socket.gethostbyaddr"}
)  # fmt: skip
_LOCAL_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"})
_INET = (socket.AF_INET, socket.AF_INET6)
_installed = False


class OffHostTraffic(RuntimeError):
    """A socket call or lookup the guard refused: it could have left the machine."""


def off_host_host(host) -> bool:
    """Whether a host (IP literal or name, as a socket call or a lookup takes it) is off
    this machine."""
    if isinstance(host, bytes):
        host = host.decode("ascii", "replace")
    text = str(host).split("%", 1)[0]  # an IPv6 scope id
    if text.lower() in _LOCAL_NAMES:
        return False
    try:
        ip = ipaddress.ip_address(text)
    except ValueError:
        return True  # a host name (or '': every interface)
    if ip.version == 6 and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return not ip.is_loopback


def off_host(family: int, address) -> str | None:
    """The address as text when a connect / send / bind to it could leave this machine,
    else None."""
    if family in _INET:
        host, port = (address[0], address[1]) if isinstance(address, tuple) else (address, None)
        if not off_host_host(host):
            return None
        return f"{host}:{port}" if family == socket.AF_INET else f"[{host}]:{port}"
    if family == getattr(socket, "AF_PACKET", None):
        return f"AF_PACKET {address!r}"
    if family == getattr(socket, "AF_CAN", None):
        name = address[0] if isinstance(address, tuple) else address
        return None if str(name).startswith("vcan") else f"AF_CAN {address!r}"
    return None  # AF_UNIX, AF_NETLINK, ...: the kernel of this machine


def _lookup(event: str, args: tuple) -> str | None:
    if event == "socket.getaddrinfo":
        host = args[0]
        if host is None:  # the wildcard of a server about to bind: checked at bind
            return None
    elif event == "socket.getnameinfo":
        host = args[0][0]
    else:
        host = args[0]
    return f"lookup of {host!r}" if off_host_host(host) else None


def _record(event: str, where: str) -> None:
    import json
    import traceback

    path = os.environ.get(LOG_ENV)
    frames = traceback.extract_stack()[:-2][-6:]  # without _record and _hook
    entry = {
        "pid": os.getpid(),
        "argv": " ".join(sys.argv)[:200],
        "event": event,
        "address": where,
        "where": " <- ".join(f"{f.filename}:{f.lineno}" for f in reversed(frames)),
    }
    if path:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(entry) + "\n")


def _hook(event: str, args: tuple) -> None:
    if event in _BY_ADDRESS:
        if args[1] is None:  # sendmsg on a connected socket: its connect was checked
            return
        try:
            family = args[0].family
        except (AttributeError, OSError):
            return
        where = off_host(family, args[1])
    elif event in _BY_NAME or event == "socket.getnameinfo":
        where = _lookup(event, args)
    else:
        return
    if where is None:
        return
    _record(event, where)
    raise OffHostTraffic(
        f"{event} {where}: refused, off-host traffic in a test (only 127.0.0.0/8 and ::1)"
    )


def install() -> None:
    """Add the hook to this interpreter (once; an audit hook cannot be removed)."""
    global _installed
    if not _installed:
        sys.addaudithook(_hook)
        _installed = True


def installed() -> bool:
    return _installed
