"""Worst-case CAN bus load of the cyclic traffic, checked before anything moves.

A classical CAN frame with an 11-bit identifier and ``n`` data bytes is 47 + 8n bits
(SOF, identifier, RTR, IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, intermission). Bit
stuffing inserts at most one bit per 4 after the first of the 34 + 8n bits from SOF to the
end of the CRC, so the worst case adds floor((34 + 8n - 1) / 4) bits.
"""

from __future__ import annotations

from dataclasses import dataclass


def frame_bits(data_bytes: int, worst_case: bool = True) -> int:
    """Bits on the wire for one standard-identifier data frame of ``data_bytes`` bytes."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classical CAN frame carries 0..8 bytes, not {data_bytes}")
    bits = 47 + 8 * data_bytes
    if worst_case:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    bits_per_cycle: int
    period_s: float
    bitrate: int

    @property
    def fraction(self) -> float:
        return self.bits_per_cycle / (self.period_s * self.bitrate)


def cyclic_load(pdo_bytes_per_node: list[list[int]], period_s: float, bitrate: int) -> BusLoad:
    """Load of one SYNC plus every node's RPDOs and TPDOs (their data sizes) per period."""
    bits = frame_bits(0)  # SYNC
    for sizes in pdo_bytes_per_node:
        bits += sum(frame_bits(n) for n in sizes)
    return BusLoad(bits, period_s, bitrate)
