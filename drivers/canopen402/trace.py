"""Bus trace of a run: every frame the master sent or received, on the run's clock, written
as a candump ``.log`` file (``can.LogReader`` reads it back).

Time stamps: in a lock-step run (the executor owning time) the SYNC of a cycle is stamped at
that cycle's run time, the frames sent before it (the RPDOs) just before it and the frames after it
(TPDOs, heartbeats, EMCY) just after it, each by its length on the wire (frame bits /
bitrate), so a faster-than-real-time run still shows the exact control period; in real time
a frame is stamped with its host receive / send time mapped onto the run clock. Frames
before the first cycle (configuration) get negative times.
"""

from __future__ import annotations

import time
from pathlib import Path

import can

from stack.io import atomic_path

from .busload import frame_bits


class BusTrace:
    def __init__(self, channel: str, bitrate: int, lock_step: bool):
        self.channel = channel
        self.bitrate = bitrate
        self.lock_step = lock_step
        self._frames: list[tuple[float, int, bytes, bool, bool]] = []  # wall or run, ...
        self._pre_run: list[int] = []  # indices of frames stamped on the wall clock
        self._run_started = False
        self._ref: tuple[float, float] = (0.0, time.time())  # (run t, wall) of last cycle
        self._wire_t = -float("inf")
        self._ref_set = False
        self._pending: list[tuple[float, int, bytes, bool]] = []

    def cycle(self, t: float) -> None:
        """The run clock reads ``t`` now (called at each read / cycle)."""
        wall = time.time()
        if not self._run_started:
            self._run_started = True
            for i in self._pre_run:  # configuration frames: before t, by wall-clock distance
                ts, *rest = self._frames[i]
                self._frames[i] = (t - (wall - ts), *rest)
            self._pre_run.clear()
        if self.lock_step or not self._ref_set:  # real time: one fixed wall <-> run map
            self._ref = (t, wall)
            self._ref_set = True

    def add(
        self, can_id: int, data: bytes, rx: bool, wall: float | None = None, at: float | None = None
    ) -> None:
        """One frame; ``at``: the run time of a SYNC being sent (lock-step)."""
        if not self._run_started:
            self._pre_run.append(len(self._frames))
            self._frames.append((wall or time.time(), can_id, data, rx, False))
            return
        if not self.lock_step:
            t, ref_wall = self._ref
            self._frames.append((t + ((wall or time.time()) - ref_wall), can_id, data, rx, False))
            return
        bits = frame_bits(len(data), worst_case=False) / self.bitrate
        if rx:  # answers and unsolicited frames: on the wire after what was there
            self._frames.append((self._wire_t, can_id, data, rx, False))
            self._wire_t += bits
        elif at is None:  # RPDOs / NMT / SDO: placed when the SYNC that follows is known
            self._pending.append((bits, can_id, data, rx))
        else:
            before = sum(b for b, *_ in self._pending)
            sync_t = max(at, self._wire_t + before)
            stamp = sync_t - before
            for b, cid, d, r in self._pending:  # sent before the SYNC, back to back
                self._frames.append((stamp, cid, d, r, False))
                stamp += b
            self._pending.clear()
            self._frames.append((sync_t, can_id, data, rx, False))
            self._wire_t = sync_t + bits

    def flush(self) -> None:
        """Frames sent after the last SYNC: on the wire after it."""
        for b, cid, d, r in self._pending:
            self._frames.append((self._wire_t, cid, d, r, False))
            self._wire_t += b
        self._pending.clear()

    def __len__(self) -> int:
        return len(self._frames)

    def write(self, path: str | Path) -> Path:
        """Write the candump log (atomically); frames in time order."""
        path = Path(path)
        self.flush()
        frames = sorted(self._frames, key=lambda f: f[0])
        with atomic_path(path) as tmp:
            with open(tmp, "w") as f:
                writer = can.CanutilsLogWriter(f, channel=self.channel)
                for stamp, can_id, data, rx, _ in frames:
                    writer.on_message_received(
                        can.Message(
                            timestamp=stamp,
                            arbitration_id=can_id,
                            data=data,
                            is_extended_id=False,
                            is_rx=rx,
                            channel=self.channel,
                        )
                    )
        return path
