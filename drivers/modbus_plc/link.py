"""The Modbus link to the PLC: endpoint options, the pymodbus client, exception texts.

TCP by default; RTU over a serial line (same register map) or Modbus/TCP over TLS with
certificate paths as options. The client talks to the one configured endpoint only; pymodbus'
sync client would reconnect on its own inside a request, so :class:`Link` refuses any request
once the link has been declared lost, and only :meth:`Link.connect` (between runs) opens it
again.
"""

from __future__ import annotations

import logging
import socket
import ssl
import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymodbus.client import ModbusSerialClient, ModbusTcpClient, ModbusTlsClient
from pymodbus.exceptions import ModbusException
from pymodbus.framer import FramerType

from stack.options import ConfigPath

from .regmap import Point, ReadBlock, RegisterMap

log = logging.getLogger(__name__)

#: Modbus exception codes and what they mean (Modbus Application Protocol v1.1b3, §7)
EXCEPTION_MEANING = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge (request accepted, still processing)",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


class SerialOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    port: str  # e.g. /dev/ttyUSB0
    baudrate: int = Field(115200, ge=1200, le=4_000_000)
    parity: Literal["N", "E", "O"] = "E"
    stopbits: Literal[1, 2] = 1
    bytesize: Literal[7, 8] = 8


class TlsOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    # files relative to the cell file
    ca_file: ConfigPath  # the PLC's certificate (or its CA): the server is verified against it
    cert_file: ConfigPath | None = None  # client certificate, for PLCs that demand one
    key_file: ConfigPath | None = None


class LinkOptions(BaseModel):
    """Where the PLC is and how long to wait for it."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    transport: Literal["tcp", "tls", "rtu"] = "tcp"
    host: str = "127.0.0.1"
    # 0: the port a simulated PLC hosted with the cell listens on (the host fills it in)
    port: int = Field(502, ge=0, le=65535)
    device_id: int = Field(1, ge=0, le=247)
    timeout_s: float = Field(0.1, gt=0, le=10)  # one request
    serial: SerialOptions | None = None
    tls: TlsOptions | None = None
    reconnect_tries: int = Field(5, ge=1, le=100)  # between runs, with backoff
    reconnect_backoff_s: float = Field(0.1, gt=0, le=10)  # first wait, doubled per try

    @model_validator(mode="after")
    def _check(self) -> LinkOptions:
        if self.transport == "rtu" and self.serial is None:
            raise ValueError("transport rtu needs serial: {port: ...}")
        if self.transport == "tls" and self.tls is None:
            raise ValueError("transport tls needs tls: {ca_file: ...}")
        return self

    def endpoint(self) -> str:
        if self.transport == "rtu":
            return f"{self.serial.port} (RTU, device {self.device_id})"
        return f"{self.host}:{self.port} ({self.transport.upper()}, device {self.device_id})"


class LinkLost(Exception):
    """The PLC did not answer or the connection is gone; no request is sent after it."""


class PlcException(Exception):
    """The PLC answered a request with a Modbus exception."""


def exception_text(code: int) -> str:
    return f"exception {code} ({EXCEPTION_MEANING.get(code, 'unknown code')})"


class WriteRefused(Exception):
    """A write to an address that is not a command of the register map."""


class Link:
    """One pymodbus sync client, used from one thread (the I/O worker, or configure).

    Writes go only to the map's command addresses (anything else is refused before the wire).
    """

    def __init__(self, options: LinkOptions, register_map: RegisterMap):
        self.opt = options
        self.client = None
        self.lost: str | None = "not connected"
        self._writable = {
            (p.table, p.address, p.type) for p in register_map.command_points().values()
        }

    def _make_client(self):
        o = self.opt
        common = dict(timeout=o.timeout_s, retries=0)
        if o.transport == "rtu":
            s = o.serial
            return ModbusSerialClient(
                s.port,
                framer=FramerType.RTU,
                baudrate=s.baudrate,
                parity=s.parity,
                stopbits=s.stopbits,
                bytesize=s.bytesize,
                **common,
            )
        if o.transport == "tls":
            t = o.tls
            ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=t.ca_file)
            if t.cert_file:
                ctx.load_cert_chain(t.cert_file, t.key_file)
            # the PLC's certificate is pinned by ca_file; PLCs rarely carry a DNS name
            ctx.check_hostname = False
            return ModbusTlsClient(o.host, port=o.port, sslctx=ctx, **common)
        return ModbusTcpClient(o.host, port=o.port, **common)

    def connect(self) -> None:
        """Open the link once; LinkLost with the reason when it cannot."""
        self.close()
        if self.opt.transport != "rtu" and self.opt.port == 0:
            self.lost = (
                f"cannot connect to {self.opt.endpoint()}: port 0 names the port of a "
                "simulated PLC hosted with the cell (simulated: valve), and none is"
            )
            raise LinkLost(self.lost)
        try:
            self.client = self._make_client()
            ok = self.client.connect()
        except (OSError, ssl.SSLError, ModbusException, RuntimeError) as exc:
            # RuntimeError: pymodbus' serial client without pyserial installed
            ok, why = False, str(exc).strip().splitlines()[0]
        else:
            why = "" if ok else self._why_not()
        if not ok:
            self.close()
            self.lost = f"cannot connect to {self.opt.endpoint()}: {why}"
            raise LinkLost(self.lost)
        # a request timeout ends the link at once (no 'retries + 3' grace)
        self.client.set_max_no_responses(0)
        self.lost = None

    def _why_not(self) -> str:
        """Why a connect failed, in words: pymodbus' client says only that it did (its own
        log line goes to the run log). TCP / TLS: one plain socket connect tells refused
        (nothing listens there) from timed out (nothing answers)."""
        o = self.opt
        if o.transport == "rtu":
            return f"cannot open serial port {o.serial.port}"
        try:
            with socket.create_connection((o.host, o.port), timeout=o.timeout_s):
                pass
        except ConnectionRefusedError:
            return (
                f"connection refused: nothing listens on port {o.port} of {o.host} (is the "
                "PLC's Modbus/TCP server on, the port right?)"
            )
        except TimeoutError:
            return (
                f"timed out after {o.timeout_s:g} s: {o.host} does not answer (PLC off, wrong "
                "address, cable or firewall)"
            )
        except OSError as exc:
            return exc.strerror or type(exc).__name__
        if o.transport == "tls":
            return "the TCP port answers but the TLS handshake failed (certificate?)"
        return "the TCP port answers but the Modbus client could not connect"

    def connect_with_backoff(self, report=log.warning) -> None:
        """Between runs: ``reconnect_tries`` attempts, the wait doubling from
        ``reconnect_backoff_s``; each failed try is reported."""
        wait = self.opt.reconnect_backoff_s
        n = self.opt.reconnect_tries
        for i in range(1, n + 1):
            try:
                self.connect()
                if i > 1:
                    report(f"modbus-plc: connected to {self.opt.endpoint()} on try {i}/{n}")
                return
            except LinkLost as exc:
                report(f"modbus-plc: connect try {i}/{n} failed: {exc}")
                if i == n:
                    raise
                time.sleep(wait)
                wait *= 2

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception:  # closing a broken socket must not raise
                pass
        self.client = None

    def declare_lost(self, why: str) -> None:
        if self.lost is None:
            self.lost = why
        self.close()

    # ------------------------------------------------------------------ requests
    def _call(self, what: str, fn, *args, **kwargs):
        if self.lost is not None or self.client is None:
            raise LinkLost(self.lost or "not connected")
        try:
            response = fn(*args, device_id=self.opt.device_id, **kwargs)
        except (ModbusException, OSError, ValueError) as exc:
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            self.declare_lost(f"{what}: {text}")
            raise LinkLost(self.lost) from None
        if response.isError():
            code = int(getattr(response, "exception_code", 0))
            raise PlcException(f"PLC answered {exception_text(code)} to {what}")
        return response

    def read_block(self, block: ReadBlock):
        """Raw values of one block: bits (list[bool]) or registers (list[int])."""
        c = self.client
        where = f"reading {block.table} {block.address}-{block.address + block.count - 1}"
        fn = {
            "coil": c.read_coils if c else None,
            "discrete_input": c.read_discrete_inputs if c else None,
            "holding_register": c.read_holding_registers if c else None,
            "input_register": c.read_input_registers if c else None,
        }[block.table]
        r = self._call(where, fn, block.address, count=block.count)
        if block.table in ("coil", "discrete_input"):
            return list(r.bits[: block.count])
        return list(r.registers)

    def read_point(self, name: str, p: Point):
        block = ReadBlock(table=p.table, address=p.address, count=p.width, names=(name,))
        raw = self.read_block(block)
        return raw[0] if p.type == "bool" else raw

    def write_point(self, name: str, p: Point, raw) -> None:
        """Write a command point; any other address is refused (WriteRefused)."""
        if (p.table, p.address, p.type) not in self._writable:
            raise WriteRefused(f"refused to write {name} ({p.where()}): not a command in the map")
        c = self.client
        what = f"writing {name} ({p.where()})"
        if p.table == "coil":
            self._call(what, c.write_coil if c else None, p.address, bool(raw))
        elif p.width == 1:
            self._call(what, c.write_register if c else None, p.address, int(raw[0]))
        else:
            self._call(what, c.write_registers if c else None, p.address, list(raw))
