"""The simulated drive's SDO server (CiA 301 7.2.4): expedited and segmented download and
upload on node ``0x600 + id`` / ``0x580 + id``; block transfers are answered with an abort
(command specifier not valid). The dictionary behind it (which objects exist, who may read
or write them, what a written value does) is the drive's: it comes in as four callables."""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

from . import cia301 as c


class Abort(Exception):
    """An SDO request the drive answers with an abort code."""

    def __init__(self, code: int):
        super().__init__(f"0x{code:08X}")
        self.code = code


@dataclass
class _Transfer:
    """A segmented SDO transfer in progress."""

    upload: bool
    index: int
    subindex: int
    data: bytearray
    toggle: int = 0
    size: int | None = None


class SdoServer:
    """``read(index, sub) -> bytes`` and ``write(index, sub, data)`` raise :class:`Abort`;
    ``lookup(index, sub)`` the dictionary entry (an expedited write without a size takes its
    length); ``aborted(index, sub, code)`` hears every abort sent."""

    def __init__(
        self,
        node_id: int,
        read: Callable[[int, int], bytes],
        write: Callable[[int, int, bytes], None],
        send: Callable[[int, bytes], None],
        lookup,
        aborted: Callable[[int, int, int], None],
    ):
        self.node_id = node_id
        self._read, self._write, self._send = read, write, send
        self._lookup, self._aborted = lookup, aborted
        self.transfer: _Transfer | None = None

    def reset(self) -> None:
        self.transfer = None

    def on_request(self, data: bytes) -> None:
        if len(data) < 8:
            return  # an SDO frame is always 8 bytes: not one
        ccs = data[0] >> 5
        index, subindex = struct.unpack_from("<HB", data, 1)
        try:
            if ccs == c.CCS_INITIATE_DOWNLOAD:
                self._initiate_download(data, index, subindex)
            elif ccs == c.CCS_DOWNLOAD_SEGMENT:
                self._download_segment(data)
            elif ccs == c.CCS_INITIATE_UPLOAD:
                self._initiate_upload(index, subindex)
            elif ccs == c.CCS_UPLOAD_SEGMENT:
                self._upload_segment(data)
            elif ccs == c.CS_ABORT:
                self.transfer = None
            else:  # block transfers: not on this drive
                raise Abort(c.ABORT_COMMAND)
        except Abort as exc:
            if self.transfer is not None:
                index, subindex = self.transfer.index, self.transfer.subindex
            self.transfer = None
            self._aborted(index, subindex, exc.code)
            self._send(
                c.SDO_TX + self.node_id, struct.pack("<BHBI", 0x80, index, subindex, exc.code)
            )

    def _initiate_download(self, data: bytes, index: int, subindex: int) -> None:
        self.transfer = None
        expedited, sized = data[0] & 0x02, data[0] & 0x01
        if expedited:
            n = (data[0] >> 2) & 0x03 if sized else 0
            payload = bytes(data[4 : 8 - n])
            if not sized:  # size not indicated: the object's own length
                obj = self._lookup(index, subindex)
                payload = payload[: max(1, len(obj) // 8)]
            self._write(index, subindex, payload)
        else:
            size = struct.unpack_from("<I", data, 4)[0] if sized else None
            self._lookup(index, subindex)
            self.transfer = _Transfer(False, index, subindex, bytearray(), 0, size)
        head = c.SCS_INITIATE_DOWNLOAD << 5
        self._send(c.SDO_TX + self.node_id, struct.pack("<BHB4x", head, index, subindex))

    def _download_segment(self, data: bytes) -> None:
        tr = self.transfer
        if tr is None or tr.upload:
            raise Abort(c.ABORT_COMMAND)
        toggle = (data[0] >> 4) & 1
        if toggle != tr.toggle:
            raise Abort(c.ABORT_TOGGLE)
        n = (data[0] >> 1) & 0x07
        tr.data += data[1 : 8 - n]
        last = data[0] & 0x01
        self._send(
            c.SDO_TX + self.node_id, bytes([c.SCS_DOWNLOAD_SEGMENT << 5 | toggle << 4]) + bytes(7)
        )
        tr.toggle ^= 1
        if last:
            self.transfer = None
            if tr.size is not None and tr.size != len(tr.data):
                raise Abort(c.ABORT_LENGTH_MISMATCH)
            self._write(tr.index, tr.subindex, bytes(tr.data))

    def _initiate_upload(self, index: int, subindex: int) -> None:
        self.transfer = None
        payload = self._read(index, subindex)
        if len(payload) <= 4:
            head = c.SCS_INITIATE_UPLOAD << 5 | (4 - len(payload)) << 2 | 0x03
            frame = struct.pack("<BHB", head, index, subindex) + payload.ljust(4, b"\x00")
        else:
            head = c.SCS_INITIATE_UPLOAD << 5 | 0x01
            frame = struct.pack("<BHBI", head, index, subindex, len(payload))
            self.transfer = _Transfer(True, index, subindex, bytearray(payload))
        self._send(c.SDO_TX + self.node_id, frame)

    def _upload_segment(self, data: bytes) -> None:
        tr = self.transfer
        if tr is None or not tr.upload:
            raise Abort(c.ABORT_COMMAND)
        toggle = (data[0] >> 4) & 1
        if toggle != tr.toggle:
            raise Abort(c.ABORT_TOGGLE)
        chunk, tr.data = bytes(tr.data[:7]), tr.data[7:]
        last = not tr.data
        head = c.SCS_UPLOAD_SEGMENT << 5 | toggle << 4 | (7 - len(chunk)) << 1 | int(last)
        self._send(c.SDO_TX + self.node_id, bytes([head]) + chunk.ljust(7, b"\x00"))
        tr.toggle ^= 1
        if last:
            self.transfer = None
