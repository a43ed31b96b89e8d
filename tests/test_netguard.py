"""The off-host guard of the test session (tests/netguard/netguard.py): on in this process
and in every Python process the tests start, refusing every address beyond 127.0.0.0/8 and
::1 - proved without risking a packet: the address check called directly, a bind (which
sends nothing), and sends from a process in a network namespace that holds only loopback,
where even a broken guard could not reach anything."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import netguard
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("family", "address"),
    [
        (socket.AF_INET, ("239.74.163.20", 43120)),  # python-can udp_multicast's group
        (socket.AF_INET, ("192.168.10.20", 502)),  # the demo cell's real PLC
        (socket.AF_INET, ("0.0.0.0", 0)),  # a wildcard bind: reachable from the network
        (socket.AF_INET, ("", 15020)),
        (socket.AF_INET, ("example.com", 80)),  # a name: not resolved, refused
        (socket.AF_INET6, ("::", 0, 0, 0)),
        (socket.AF_INET6, ("ff15::1", 43120, 0, 0)),
        (socket.AF_INET6, ("fe80::1%eth0", 80, 0, 2)),
    ],
)
def test_off_host_addresses_are_refused(family, address):
    where = netguard.off_host(family, address)
    assert where is not None and str(address[0]) in where


@pytest.mark.parametrize(
    ("family", "address"),
    [
        (socket.AF_INET, ("127.0.0.1", 15020)),
        (socket.AF_INET, ("127.3.2.1", 0)),
        (socket.AF_INET, ("localhost", 80)),
        (socket.AF_INET6, ("::1", 80, 0, 0)),
        (socket.AF_INET6, ("::ffff:127.0.0.1", 80, 0, 0)),
        (socket.AF_UNIX, "/tmp/some.sock"),
        (socket.AF_UNIX, b"\0abstract"),
    ],
)
def test_addresses_on_this_machine_pass(family, address):
    assert netguard.off_host(family, address) is None


def test_the_guard_is_on_here_and_in_child_processes():
    assert netguard.installed()
    child = subprocess.run(
        [sys.executable, "-c", "import sys; print('netguard' in sys.modules)"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert child.stdout.strip() == "True", child.stderr


def test_loopback_traffic_goes_through_the_guard():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        with socket.create_connection(("localhost", server.getsockname()[1]), timeout=5):
            peer, _ = server.accept()
            peer.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.sendto(b"x", ("127.0.0.1", 9))
    a, b = socket.socketpair()
    a.sendall(b"x")
    assert b.recv(1) == b"x"
    a.close()
    b.close()
    assert socket.getaddrinfo("localhost", 80)


def test_a_wildcard_bind_raises_and_is_logged(tmp_path, monkeypatch):
    """In this process (a bind sends nothing, so a broken guard would risk no packet)."""
    log = tmp_path / "refused.jsonl"
    monkeypatch.setenv(netguard.LOG_ENV, str(log))  # not the session's log
    with socket.socket() as s, pytest.raises(netguard.OffHostTraffic, match="0.0.0.0"):
        s.bind(("0.0.0.0", 0))
    (entry,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert entry["event"] == "socket.bind" and entry["address"] == "0.0.0.0:0"
    assert "test_netguard.py" in entry["where"]


_SENDS = """
import socket, sys
def attempt(what, call):
    try:
        call()
        print(what, "SENT")
    except Exception as exc:
        print(what, type(exc).__name__, exc)
udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
attempt("multicast", lambda: udp.sendto(b"x", ("239.74.163.20", 43120)))
tcp = socket.socket()
tcp.settimeout(2)
attempt("connect", lambda: tcp.connect(("192.0.2.1", 9)))
"""


def _unshare_unavailable() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "no unshare / ip here"
    r = subprocess.run(["unshare", "-n", "true"], capture_output=True, text=True, timeout=30)
    return None if r.returncode == 0 else f"unshare -n not allowed: {r.stderr.strip()}"


def test_off_host_sends_are_refused_in_a_loopback_only_namespace(tmp_path):
    """A guarded child refuses a multicast send and a connect to a TEST-NET address; an
    unguarded one (``python -S``: no sitecustomize) shows that the namespace would have
    stopped them anyway."""
    reason = _unshare_unavailable()
    if reason:
        pytest.skip(reason)
    log = tmp_path / "refused.jsonl"

    def in_namespace(*python_args: str) -> str:
        cmd = " ".join(["exec", sys.executable, *python_args, "-c", '"$SENDS"'])
        r = subprocess.run(
            ["unshare", "-n", "sh", "-c", f"ip link set lo up && {cmd}"],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "SENDS": _SENDS, netguard.LOG_ENV: str(log)},
        )
        assert r.returncode == 0, r.stderr
        return r.stdout

    guarded = in_namespace()
    assert "multicast OffHostTraffic" in guarded and "connect OffHostTraffic" in guarded
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["address"] for e in entries] == ["239.74.163.20:43120", "192.0.2.1:9"]
    assert [e["event"] for e in entries] == ["socket.sendto", "socket.connect"]

    unguarded = in_namespace("-S")
    assert "SENT" not in unguarded, unguarded  # the namespace: no route off the machine
    assert "OffHostTraffic" not in unguarded and "unreachable" in unguarded.lower()


_PROBE = """
import socket, subprocess, sys

def test_in_process_refusal_swallowed():
    try:
        socket.socket().bind(("0.0.0.0", 0))
    except Exception:
        pass

def test_refusal_in_a_child_swallowed():
    code = "import socket\\ntry:\\n    socket.socket().bind(('', 0))\\nexcept Exception:\\n    pass"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0

def test_loopback_only():
    socket.socket().bind(("127.0.0.1", 0))
"""


def test_a_refusal_fails_its_test_even_when_the_code_swallows_it(tmp_path):
    """A pytest session with this conftest, on a probe file: the test whose code (or whose
    child process) caught the guard's exception still fails, naming the address; the
    loopback-only test passes. (Binds only: nothing could be sent even without the guard.)"""
    probe = tmp_path / "test_probe.py"
    probe.write_text(_PROBE)
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "tests.conftest", "-p", "no:cacheprovider",
         "--rootdir", str(tmp_path), "-c", os.devnull, str(probe)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
        env={**os.environ, netguard.LOG_ENV: str(tmp_path / "refused.jsonl")},
    )  # fmt: skip
    assert "2 failed, 1 passed" in r.stdout, r.stdout + r.stderr
    assert "off-host traffic during call: socket.bind 0.0.0.0:0" in r.stdout
    assert "off-host traffic during call: socket.bind :0 by pid" in r.stdout
