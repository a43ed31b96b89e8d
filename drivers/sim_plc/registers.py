"""The simulated PLC's own reading of a register map, written from docs/plc.md ("Register
contract"), not from the driver: a PLC programmer types the same table into the PLC.

A map is ``{commands: {name: entry}, feedback: {name: entry}}``, each entry
``{table, address, type, word_order, byte_order, scale, unit}``: tables ``coil``,
``discrete_input``, ``holding_register``, ``input_register``; types ``bool`` (bit tables),
``uint16``, ``int16``, ``uint32``, ``int32``, ``float32`` (registers; 32-bit types take two,
``word_order`` big = high word first, ``byte_order`` little swaps the two bytes of each
register); addresses 0-based as on the wire; raw value = engineering value × scale.

Values are packed here with :mod:`struct` (Modbus registers are big-endian 16-bit words), on
purpose not with the helpers the driver uses: two readings of one table that disagree show up
as a test failure instead of agreeing on the same mistake.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import yaml

TABLES = ("coil", "discrete_input", "holding_register", "input_register")
BIT_TABLES = frozenset({"coil", "discrete_input"})
WRITABLE = frozenset({"coil", "holding_register"})  # the Modbus write functions reach these
_FORMAT = {"uint16": "H", "int16": "h", "uint32": "I", "int32": "i", "float32": "f"}
_KEYS = {"table", "address", "type", "word_order", "byte_order", "scale", "unit"}

#: what the PLC program of the contract needs; other names are served as plain registers
REQUIRED = {
    "commands": ("valve_open", "heartbeat"),
    "feedback": ("valve_open", "estop_chain_closed", "door_closed", "plc_ready", "paint_pressure"),
}


class MapError(ValueError):
    """A register map the simulated PLC cannot be programmed with (one line, naming the
    entry)."""


@dataclass(frozen=True)
class Signal:
    """One mapped signal."""

    name: str
    direction: str  # "commands" (the stack writes) or "feedback" (the stack reads)
    table: str
    address: int
    type: str = "bool"
    word_order: str = "big"
    byte_order: str = "big"
    scale: float = 1.0
    unit: str = ""

    @property
    def width(self) -> int:
        return 2 if self.type in ("uint32", "int32", "float32") else 1

    @property
    def addresses(self) -> range:
        return range(self.address, self.address + self.width)

    def where(self) -> str:
        last = f"-{self.address + self.width - 1}" if self.width > 1 else ""
        return f"{self.table} {self.address}{last}"

    def pack(self, value: float | bool) -> list[int] | bool:
        """Engineering value -> a bit or this signal's registers (saturated to the type's
        range, as a PLC's conversion block does)."""
        if self.type == "bool":
            return bool(value)
        raw = float(value) * self.scale
        fmt = _FORMAT[self.type]
        if fmt != "f":
            bits = 16 * self.width
            lo, hi = (
                (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
                if fmt.islower()
                else (0, (1 << bits) - 1)
            )
            raw = min(max(round(raw), lo), hi) if math.isfinite(raw) else 0
        data = struct.pack(">" + fmt, raw)
        words = [int.from_bytes(data[i : i + 2], "big") for i in range(0, len(data), 2)]
        if self.word_order == "little":
            words.reverse()
        if self.byte_order == "little":
            words = [((w & 0xFF) << 8) | (w >> 8) for w in words]
        return words

    def unpack(self, raw: list[int] | bool) -> float | bool:
        """A bit or this signal's registers -> engineering value."""
        if self.type == "bool":
            return bool(raw)
        words = list(raw)
        if self.byte_order == "little":
            words = [((w & 0xFF) << 8) | (w >> 8) for w in words]
        if self.word_order == "little":
            words.reverse()
        data = b"".join(int(w & 0xFFFF).to_bytes(2, "big") for w in words)
        raw = struct.unpack(">" + _FORMAT[self.type], data)[0]
        return raw if self.scale == 1 and self.type != "float32" else raw / self.scale


@dataclass(frozen=True)
class PlcMap:
    """The register map the PLC is programmed with."""

    signals: dict[str, Signal]  # keyed "commands.x" / "feedback.y"

    def command(self, name: str) -> Signal | None:
        return self.signals.get(f"commands.{name}")

    def feedback(self, name: str) -> Signal | None:
        return self.signals.get(f"feedback.{name}")

    def of(self, direction: str) -> dict[str, Signal]:
        return {s.name: s for s in self.signals.values() if s.direction == direction}

    def to_dict(self) -> dict:
        """The map in its YAML form."""
        out: dict = {"commands": {}, "feedback": {}}
        for s in self.signals.values():
            out[s.direction][s.name] = {
                "table": s.table, "address": s.address, "type": s.type,
                "word_order": s.word_order, "byte_order": s.byte_order, "scale": s.scale,
                "unit": s.unit,
            }  # fmt: skip
        return out

    def at(self, table: str, address: int) -> Signal | None:
        """The signal occupying ``table`` ``address``, if any."""
        for s in self.signals.values():
            if s.table == table and address in s.addresses:
                return s
        return None

    @classmethod
    def parse(cls, data: object, where: str = "register map") -> PlcMap:
        if not isinstance(data, dict):
            raise MapError(f"{where}: must be a mapping with commands: and feedback:")
        extra = set(data) - {"commands", "feedback"}
        if extra:
            raise MapError(f"{where}: unknown key {sorted(extra)[0]!r} (commands, feedback)")
        signals: dict[str, Signal] = {}
        taken: dict[tuple[str, int], str] = {}
        for direction in ("commands", "feedback"):
            entries = data.get(direction) or {}
            if not isinstance(entries, dict):
                raise MapError(f"{where}: {direction} must be a mapping of signal: entry")
            for name in REQUIRED[direction]:
                if name not in entries:
                    raise MapError(f"{where}: {direction}.{name} is required (docs/plc.md)")
            for name, entry in entries.items():
                key = f"{direction}.{name}"
                s = _signal(str(name), direction, entry, f"{where}: {key}")
                for a in s.addresses:
                    other = taken.get((s.table, a))
                    if other is not None:
                        raise MapError(f"{where}: {key} ({s.where()}) overlaps {other}")
                    taken[(s.table, a)] = f"{key} ({s.where()})"
                signals[key] = s
        hb = signals["commands.heartbeat"]
        if hb.type in ("bool", "float32") or hb.scale != 1:
            raise MapError(f"{where}: commands.heartbeat must be an integer register, scale 1")
        return cls(signals)

    @classmethod
    def load(cls, path: str | Path) -> PlcMap:
        """A map from a YAML file: the map itself, or a cell file (its
        ``hardware.valve.register_map``)."""
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as exc:
            raise MapError(f"{p}: {str(exc).splitlines()[0]}") from None
        if isinstance(data, dict) and "hardware" in data:
            valve = (data.get("hardware") or {}).get("valve") or {}
            if "register_map" not in valve:
                raise MapError(f"{p}: hardware.valve has no register_map")
            return cls.parse(valve["register_map"], f"{p}: hardware.valve.register_map")
        return cls.parse(data, str(p))


def _signal(name: str, direction: str, entry: object, where: str) -> Signal:
    if not isinstance(entry, dict):
        raise MapError(f"{where}: must be a mapping {{table, address, ...}}")
    unknown = set(entry) - _KEYS
    if unknown:
        raise MapError(f"{where}: unknown key {sorted(unknown)[0]!r}")
    table = entry.get("table")
    if table not in TABLES:
        raise MapError(f"{where}.table: {table!r} is not one of {', '.join(TABLES)}")
    address = entry.get("address")
    if isinstance(address, bool) or not isinstance(address, int) or not 0 <= address <= 65535:
        raise MapError(f"{where}.address: {address!r} is not an address 0...65535")
    kind = entry.get("type", "bool")
    if kind != "bool" and kind not in _FORMAT:
        raise MapError(f"{where}.type: {kind!r} is not bool or one of {', '.join(_FORMAT)}")
    if (table in BIT_TABLES) != (kind == "bool"):
        raise MapError(f"{where}.type: {kind} does not fit table {table}")
    for key in ("word_order", "byte_order"):
        if entry.get(key, "big") not in ("big", "little"):
            raise MapError(f"{where}.{key}: {entry[key]!r} is not big or little")
    scale = entry.get("scale", 1.0)
    if (
        isinstance(scale, bool)
        or not isinstance(scale, int | float)
        or not scale
        or not math.isfinite(scale)
    ):
        raise MapError(f"{where}.scale: {scale!r} is not a finite non-zero number")
    if direction == "commands" and table not in WRITABLE:
        raise MapError(f"{where}: a command cannot live in {table} (read-only on Modbus)")
    s = Signal(
        name,
        direction,
        table,
        address,
        kind,
        entry.get("word_order", "big"),
        entry.get("byte_order", "big"),
        float(scale),
        str(entry.get("unit", "")),
    )
    if s.address + s.width - 1 > 65535:
        raise MapError(f"{where}: {kind} at {address} runs past address 65535")
    return s
