"""The register map of the paint-supply PLC: which Modbus address carries which signal.

One :class:`Point` per signal: a table (coil, discrete input, holding register, input
register), an address (0-based, as on the wire), a value type and, for registers, a scale and
unit (``raw = value × scale``: paint pressure in bar × 100 is ``scale: 100, unit: bar``).
32-bit values take two registers; their word and byte order are configurable. Conversion
uses pymodbus' own helpers (``ModbusClientMixin.convert_to_registers`` / ``..._from_...``);
byte order "little" swaps the two bytes of each register around them (pymodbus has word
order only).

The map is read from the cell config and checked at parse time: unknown tables or types,
addresses outside 0…65535, a type that does not fit its table, commands in a read-only
table and overlapping addresses are one-line errors naming the entry.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymodbus.client.mixin import ModbusClientMixin

Table = Literal["coil", "discrete_input", "holding_register", "input_register"]
ValueType = Literal["bool", "uint16", "int16", "uint32", "int32", "float32"]
Order = Literal["big", "little"]

BIT_TABLES = frozenset({"coil", "discrete_input"})
WRITABLE_TABLES = frozenset({"coil", "holding_register"})

_DT = ModbusClientMixin.DATATYPE
_DATATYPE = {
    "uint16": _DT.UINT16,
    "int16": _DT.INT16,
    "uint32": _DT.UINT32,
    "int32": _DT.INT32,
    "float32": _DT.FLOAT32,
}
_RANGE = {
    "uint16": (0, 0xFFFF),
    "int16": (-0x8000, 0x7FFF),
    "uint32": (0, 0xFFFFFFFF),
    "int32": (-0x80000000, 0x7FFFFFFF),
}


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Point(_Model):
    """One signal at one address."""

    table: Table
    address: int = Field(ge=0, le=65535)
    type: ValueType = "bool"
    word_order: Order = "big"  # 32-bit types: which register holds the high word
    byte_order: Order = "big"  # within each register
    scale: float = 1.0  # raw register value = engineering value × scale
    unit: str = ""

    @model_validator(mode="after")
    def _check(self) -> Point:
        bits = self.table in BIT_TABLES
        if bits != (self.type == "bool"):
            want = "bool" if bits else "one of uint16/int16/uint32/int32/float32"
            raise ValueError(f"type {self.type} does not fit table {self.table} (use {want})")
        if self.address + self.width - 1 > 65535:
            raise ValueError(f"{self.type} at {self.address} runs past address 65535")
        if not (math.isfinite(self.scale) and self.scale != 0):
            raise ValueError(f"scale must be a finite non-zero number, got {self.scale}")
        return self

    @property
    def width(self) -> int:
        """Addresses taken: 1 bit, 1 or 2 registers."""
        return 2 if self.type in ("uint32", "int32", "float32") else 1

    @property
    def span(self) -> range:
        return range(self.address, self.address + self.width)

    def where(self) -> str:
        last = f"-{self.address + self.width - 1}" if self.width > 1 else ""
        return f"{self.table} {self.address}{last}"

    # ------------------------------------------------------------------ conversion
    def encode(self, value: float | bool) -> bool | list[int]:
        """Engineering value → a bit or the registers to write; ValueError if it cannot be
        represented (out of the type's range after scaling, not finite)."""
        if self.type == "bool":
            return bool(value)
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{value} is not a finite number")
        raw = value * self.scale
        dt = _DATATYPE[self.type]
        if self.type != "float32":
            raw = round(raw)
            lo, hi = _RANGE[self.type]
            if not lo <= raw <= hi:
                raise ValueError(
                    f"{value:g} {self.unit}".rstrip() + f" × {self.scale:g} is outside {self.type}"
                )
        regs = ModbusClientMixin.convert_to_registers(raw, dt, word_order=self.word_order)
        return _swap_bytes(regs) if self.byte_order == "little" else regs

    def decode(self, raw: bool | list[int]) -> float | bool:
        """A bit or this point's registers → engineering value."""
        if self.type == "bool":
            return bool(raw)
        regs = list(raw)
        if self.byte_order == "little":
            regs = _swap_bytes(regs)
        dt = _DATATYPE[self.type]
        value = ModbusClientMixin.convert_from_registers(regs, dt, word_order=self.word_order)
        return float(value) / self.scale


def _swap_bytes(regs: list[int]) -> list[int]:
    return [((r & 0xFF) << 8) | (r >> 8) for r in regs]


class Commands(_Model):
    """What the stack writes. Only these addresses are ever written."""

    valve_open: Point
    heartbeat: Point  # a counter the stack changes every cycle (PLC watchdog)
    atomising_air_on: Point | None = None
    fan_air_on: Point | None = None
    flow_setpoint: Point | None = None  # fraction of full flow, as the map scales it
    atomising_air_setpoint: Point | None = None
    fan_air_setpoint: Point | None = None
    # the program handshake (docs/plc.md): set while a program runs; the PLC's heartbeat
    # watchdog is armed by it, so a heartbeat that stops after the program ended is no fault
    program_active: Point | None = None
    # production-line handshake (spraystack deploy serve, docs/deploy.md)
    cycle_done: Point | None = None  # the stack: program finished, result_code is valid
    result_code: Point | None = None  # the stack: 0 = good part, else the exit code


class Feedback(_Model):
    """What the stack reads every cycle."""

    valve_open: Point  # flow switch / needle position
    estop_chain_closed: Point
    door_closed: Point
    plc_ready: Point
    paint_pressure: Point  # in the point's unit (bar in the default map)
    flow: Point | None = None
    fault_code: Point | None = None
    # production-line handshake (spraystack deploy serve, docs/deploy.md)
    part_present: Point | None = None  # a part is in the booth, fixtured
    cycle_start: Point | None = None  # the line asks for a cycle (rising edge)
    operator_reset: Point | None = None  # the operator acknowledged a fault (rising edge)


class RegisterMap(_Model):
    commands: Commands
    feedback: Feedback

    @model_validator(mode="after")
    def _check(self) -> RegisterMap:
        for name, p in self.command_points().items():
            if p.table not in WRITABLE_TABLES:
                raise ValueError(
                    f"commands.{name}: {p.table} is read-only on Modbus "
                    "(commands go to a coil or a holding register)"
                )
        hb = self.commands.heartbeat
        if hb.type == "bool" or hb.type == "float32" or hb.scale != 1:
            raise ValueError("commands.heartbeat: must be an integer register with scale 1")
        taken: dict[tuple[str, int], str] = {}
        for name, p in self.points().items():
            for a in p.span:
                other = taken.get((p.table, a))
                if other is not None:
                    raise ValueError(f"{name} ({p.where()}) overlaps {other} at {p.table} {a}")
                taken[(p.table, a)] = f"{name} ({p.where()})"
        return self

    def command_points(self) -> dict[str, Point]:
        return {k: v for k, v in self.commands if v is not None}

    def feedback_points(self) -> dict[str, Point]:
        return {k: v for k, v in self.feedback if v is not None}

    def points(self) -> dict[str, Point]:
        """Every mapped signal, named ``commands.x`` / ``feedback.y``."""
        out = {f"commands.{k}": v for k, v in self.command_points().items()}
        out.update({f"feedback.{k}": v for k, v in self.feedback_points().items()})
        return out

    def read_blocks(self) -> list[ReadBlock]:
        """Feedback grouped into contiguous runs per table: one request per run each cycle
        (a read across an unmapped gap would be refused by a PLC that maps no gap)."""
        by_table: dict[str, list[tuple[str, Point]]] = {}
        for name, p in self.feedback_points().items():
            by_table.setdefault(p.table, []).append((name, p))
        blocks: list[ReadBlock] = []
        for table, entries in by_table.items():
            entries.sort(key=lambda e: e[1].address)
            run: list[tuple[str, Point]] = []
            for name, p in entries:
                if run and p.address != run[-1][1].address + run[-1][1].width:
                    blocks.append(ReadBlock.of(table, run))
                    run = []
                run.append((name, p))
            blocks.append(ReadBlock.of(table, run))
        return blocks


class ReadBlock(_Model):
    table: Table
    address: int
    count: int
    names: tuple[str, ...]

    @classmethod
    def of(cls, table: str, run: list[tuple[str, Point]]) -> ReadBlock:
        first, last = run[0][1], run[-1][1]
        return cls(
            table=table,
            address=first.address,
            count=last.address + last.width - first.address,
            names=tuple(n for n, _ in run),
        )


DEFAULT_MAP_PATH = Path(__file__).with_name("default_map.yaml")


def default_map() -> RegisterMap:
    """The demo cell's map (``default_map.yaml`` beside this module; docs/plc.md)."""
    data = yaml.safe_load(DEFAULT_MAP_PATH.read_text(encoding="utf-8"))
    return RegisterMap.model_validate(data)
