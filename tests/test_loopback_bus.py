"""The loopback CAN bus (drivers/canbus/loopback.py): python-can-remote's server on
127.0.0.1 over a python-can virtual channel, reached with python-can's ``remote``
interface; one port per bus, never shared, never off the machine."""

from __future__ import annotations

import threading
import time

import can
import pytest

from drivers.canbus.loopback import LoopbackCanServer, serve_address, shutdown_bus


def _msg(can_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def _recv_id(bus: can.BusABC, can_id: int, timeout_s: float = 5.0) -> can.Message | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == can_id:
            return msg
    return None


@pytest.mark.parametrize(
    ("channel", "expect"),
    [
        ("ws://127.0.0.1:0/", ("127.0.0.1", 0)),
        ("ws://127.0.0.1/", ("127.0.0.1", 0)),
        ("ws://localhost:15022/", ("127.0.0.1", 15022)),
        ("127.0.0.2:15022", ("127.0.0.2", 15022)),
    ],
)
def test_serve_address_takes_loopback(channel, expect):
    assert serve_address(channel) == expect


@pytest.mark.parametrize(
    "channel",
    ["ws://0.0.0.0:15022/", "ws://192.168.10.5:15022/", "ws://[::]:1/", "wss://127.0.0.1:1/",
     "ws://cell-pc:15022/", "ws://127.0.0.1:port/"],
)  # fmt: skip
def test_serve_address_refuses_anything_else(channel):
    with pytest.raises(ValueError):
        serve_address(channel)


def test_a_client_and_an_attached_device_exchange_frames():
    """The device's frames reach the client; the client's reach the device at once, in the
    connection's thread (no thread of the device's own waits on a queue)."""
    server = LoopbackCanServer()
    got: list[tuple[int, str]] = []
    device = server.attach(
        lambda msg: got.append((msg.arbitration_id, threading.current_thread().name))
    )
    client = can.Bus(**server.bus_options())
    try:
        assert server.url == f"ws://127.0.0.1:{server.port}/" and server.port > 0
        client.send(_msg(0x80))
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got and got[0][0] == 0x80 and got[0][1] != threading.current_thread().name
        device.send(_msg(0x181, b"\x37\x06"))
        answer = _recv_id(client, 0x181)
        assert answer is not None and bytes(answer.data) == b"\x37\x06"
        assert [cid for cid, _ in got] == [0x80]  # the device never hears itself
    finally:
        shutdown_bus(client)
        device.shutdown()
        server.close()


def test_two_servers_never_share_frames_nor_a_port():
    a, b = LoopbackCanServer(), LoopbackCanServer()
    ca, cb = can.Bus(**a.bus_options()), can.Bus(**b.bus_options())
    da = a.bus()
    try:
        assert a.port != b.port and a.channel != b.channel
        with pytest.raises(OSError):  # a listening port is exclusive
            LoopbackCanServer(port=a.port)
        da.send(_msg(0x701, b"\x05"))
        assert _recv_id(ca, 0x701) is not None
        assert _recv_id(cb, 0x701, timeout_s=0.5) is None
    finally:
        for bus in (ca, cb):
            shutdown_bus(bus)
        da.shutdown()
        a.close()
        b.close()


def test_a_client_sees_the_bus_gone_and_closes_quickly():
    """The server stops (a killed virtual cell): receiving raises, and the client's shutdown
    returns within its bound instead of waiting for a goodbye that never comes."""
    server = LoopbackCanServer()
    client = can.Bus(**server.bus_options())
    server.close()
    with pytest.raises(Exception):  # noqa: B017 - python-can-remote raises its own kind
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            client.recv(0.1)
    t0 = time.monotonic()
    shutdown_bus(client, timeout_s=1.0)
    assert time.monotonic() - t0 < 2.0
