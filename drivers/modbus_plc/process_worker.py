"""The I/O worker in a process of its own, so the PLC link never competes with the control
loop for the interpreter lock (issue 19: a worker thread stalled by the loop's process, or
stalling it, is a late heartbeat or a late cycle).

The child (``python -m drivers.modbus_plc.process_worker``, started with the same
interpreter) runs the same exchange as the thread worker (:class:`~.worker.IoWorker`, free
pacing on the host clock) on its own connection. The two sides share one memory block (an
unlinked temporary file both map, an array of float64):

* commands: the loop writes a command value and when it changed, bumps a sequence number and
  writes one byte to a wake-up pipe (non-blocking: the valve event does not wait for the
  next tick);
* feedback: the child publishes every snapshot (values, stamp) under a sequence lock; the
  loop copies the latest complete one and never waits (a snapshot being written is skipped:
  the previous one is returned);
* the commands the PLC took (``acked``), the heartbeat hold (fail-safe: stop the heartbeat
  so the PLC watchdog closes the valve), stop.

Rare events (link lost, an exception answer, the child's log lines, its statistics) come as
JSON lines over a pipe that a parent thread reads while blocked (it takes the interpreter
lock only when a line arrives). ``time.perf_counter`` (CLOCK_MONOTONIC) is system-wide on
Linux, so stamps compare across the two processes. The child ends when the parent does
(its heartbeat stops with it: the PLC watchdog acts).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import mmap
import os
import select
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict

from .link import Link, LinkLost, LinkOptions
from .regmap import RegisterMap
from .worker import Snapshot, WorkerStats

log = logging.getLogger(__name__)

# the shared block: control words, then commands, change times, acked, feedback
_CMD_SEQ, _FB_SEQ, _FB_STAMP, _LOST, _STOP, _HOLD_HB, _GO, _EXCHANGES = range(8)
_N_CTRL = 8


class _Layout:
    """Offsets of the shared block for ``n_cmd`` commands and ``n_fb`` feedback values."""

    def __init__(self, n_cmd: int, n_fb: int):
        self.cmd = _N_CTRL
        self.changed = self.cmd + n_cmd
        self.acked = self.changed + n_cmd
        self.fb = self.acked + n_cmd
        self.size = self.fb + n_fb


def _map_block(fd: int, n: int):
    mm = mmap.mmap(fd, n * 8)
    return mm, memoryview(mm).cast("d")


class ProcessWorker:
    """Same face as :class:`~.worker.IoWorker` (free pacing only): ``set_command``,
    ``snapshot``, ``desired``, ``acked_value``, ``lost``, ``error``, ``stats``, ``start`` /
    ``stop``."""

    stepped = False

    def __init__(self, link_options: LinkOptions, register_map: RegisterMap, period_s: float,
                 watchdog_s: float | None = None):  # fmt: skip
        self.map = register_map
        self.period_s = float(period_s)
        self.watchdog_s = watchdog_s
        self.commands = register_map.command_points()
        self.feedback = register_map.feedback_points()
        self.blocks = register_map.read_blocks()
        self._cmd_names = [n for n in self.commands if n != "heartbeat"]
        self._fb_names = list(self.feedback)
        self._fb_bool = [self.feedback[n].type == "bool" for n in self._fb_names]
        self._index = {n: i for i, n in enumerate(self._cmd_names)}
        # bits start False (valve closed, air off); values unset until the stack sets them
        self.desired: dict[str, float | bool | None] = {
            n: (False if self.commands[n].type == "bool" else None) for n in self._cmd_names
        }
        self._lay = _Layout(len(self._cmd_names), len(self._fb_names))
        self._config = {
            "link": link_options.model_dump(mode="json"),
            "map": register_map.model_dump(mode="json"),
            "period_s": self.period_s,
            "watchdog_s": watchdog_s,
            "commands": self._cmd_names,
            "parent": os.getpid(),
        }
        self._proc: subprocess.Popen | None = None
        self._mm = self._block = None
        self._wake_w: int | None = None
        self._snap = Snapshot({}, -math.inf)
        self._snap_seq = -1.0
        self._lost: str | None = None
        self.error: str | None = None
        self.stats = WorkerStats()
        self._reader: threading.Thread | None = None
        self._stats_in = threading.Event()
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    def spawn(self) -> None:
        """Start the child (it imports while the parent still configures); it connects when
        :meth:`start` says go."""
        if self._proc is not None:
            return
        fd, path = tempfile.mkstemp(prefix="spraystack-modbus-", dir=_shm_dir())
        os.unlink(path)  # only the two mappings keep it
        os.ftruncate(fd, self._lay.size * 8)
        self._mm, self._block = _map_block(fd, self._lay.size)
        b, lay = self._block, self._lay
        b[_FB_STAMP] = -math.inf
        for i, v in enumerate(self.desired.values()):
            b[lay.cmd + i] = math.nan if v is None else float(v)
            b[lay.acked + i] = math.nan
        for i in range(len(self._fb_names)):
            b[lay.fb + i] = math.nan
        wake_r, self._wake_w = os.pipe()
        msg_r, msg_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                __name__,
                "--block",
                str(fd),
                "--wake",
                str(wake_r),
                "--messages",
                str(msg_w),
            ],  # fmt: skip
            stdin=subprocess.PIPE,
            pass_fds=(fd, wake_r, msg_w),
            close_fds=True,
        )
        for own in (fd, wake_r, msg_w):
            os.close(own)
        self._proc.stdin.write(json.dumps(self._config).encode())
        self._proc.stdin.close()
        self._messages = os.fdopen(msg_r, "r", encoding="utf-8")
        self._reader = threading.Thread(target=self._read_messages, name="modbus-io-messages",
                                        daemon=True)  # fmt: skip
        self._reader.start()

    def start(self, first_snapshot_s: float = 15.0) -> None:
        """Let the child connect and run; returns once its first snapshot is published
        (LinkLost if the child cannot connect or does not answer in ``first_snapshot_s``)."""
        if self._started:
            return
        self.spawn()
        self._started = True
        self.stats.started_at = time.perf_counter()
        b = self._block
        b[_GO] = 1.0
        self._kick()
        deadline = time.perf_counter() + first_snapshot_s
        while b[_FB_SEQ] < 2 and self.lost is None:
            if time.perf_counter() > deadline or self._proc.poll() is not None:
                why = "no first snapshot from the I/O process"
                if self._proc.poll() is not None:
                    why = f"the I/O process ended (exit code {self._proc.returncode})"
                self.stop()
                raise LinkLost(f"{why} after {first_snapshot_s:g} s")
            time.sleep(0.002)
        if self.lost is not None:
            # the child raises the shared flag first, then sends why: wait for the why
            until = time.perf_counter() + 1.0
            while self._lost is None and time.perf_counter() < until:
                time.sleep(0.002)
            text = self.lost
            self.stop()
            raise LinkLost(text)

    def stop(self, timeout_s: float = 3.0) -> None:
        """End the child (its heartbeat stops with it) and collect its statistics."""
        if self._proc is None:
            return
        if self._proc.poll() is None:
            self._block[_STOP] = 1.0
            self._kick()
            self._stats_in.wait(timeout_s)
            try:
                self._proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(2.0)
        if self.stats.stopped_at is None:
            self.stats.stopped_at = time.perf_counter()
        if self._reader is not None:
            self._reader.join(1.0)
        if self._wake_w is not None:
            os.close(self._wake_w)
            self._wake_w = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None and not self._block[_LOST]

    # ------------------------------------------------------------------ control-loop side
    def set_command(self, name: str, value) -> None:
        """Non-blocking: the child sends it at once."""
        i = self._index.get(name)
        if i is None:
            raise KeyError(f"{name} is not a mapped command")
        if self.desired[name] != value:
            self.desired[name] = value
            b, lay = self._block, self._lay
            b[lay.cmd + i] = float(value)
            b[lay.changed + i] = time.perf_counter()
            b[_CMD_SEQ] += 1.0
            self._kick()

    def hold_heartbeat_now(self) -> None:
        """Fail-safe: stop the heartbeat (the PLC watchdog then closes the valve)."""
        self._block[_HOLD_HB] = 1.0
        self._kick()

    def acked_value(self, name: str, default=None):
        i = self._index.get(name)
        v = math.nan if i is None else self._block[self._lay.acked + i]
        if math.isnan(v):
            return default
        return bool(v) if self.commands[name].type == "bool" else v

    @property
    def acked(self) -> dict:
        return {n: v for n in self._cmd_names if (v := self.acked_value(n)) is not None}

    @property
    def snapshot(self) -> Snapshot:
        """The latest complete snapshot (never waits)."""
        b, lay = self._block, self._lay
        seq = b[_FB_SEQ]
        if seq == self._snap_seq or int(seq) % 2:
            return self._snap
        raw = b[lay.fb : lay.fb + len(self._fb_names)].tolist()
        stamp = b[_FB_STAMP]
        if b[_FB_SEQ] != seq:
            return self._snap
        values = {
            n: (bool(v) if is_bool else v)
            for n, v, is_bool in zip(self._fb_names, raw, self._fb_bool, strict=True)
            if not math.isnan(v)
        }
        self._snap = Snapshot(values, stamp, int(seq) // 2)
        self._snap_seq = seq
        return self._snap

    @property
    def lost(self) -> str | None:
        if self._lost is None and self._block is not None and self._block[_LOST]:
            return "link to the PLC lost"
        return self._lost

    def refresh_stats(self, timeout_s: float = 2.0) -> WorkerStats:
        """The child's statistics so far (a running child is asked for them)."""
        if self.running:
            self._stats_in.clear()
            self._kick(b"r")
            self._stats_in.wait(timeout_s)
        return self.stats

    def _kick(self, what: bytes = b"k") -> None:
        if self._wake_w is None:
            return
        try:
            os.write(self._wake_w, what)
        except (BlockingIOError, BrokenPipeError, OSError):
            pass  # a wake-up is already pending, or the child is gone

    def _read_messages(self) -> None:
        for line in self._messages:
            try:
                m = json.loads(line)
            except ValueError:
                continue
            kind = m.get("kind")
            if kind == "lost":
                self._lost = m["text"]
            elif kind == "error":
                self.error = self.error or m["text"]
            elif kind == "log":
                log.log(int(m["level"]), "%s", m["text"])
            elif kind == "stats":
                stats = m["stats"]
                if stats:
                    stats["valve_trace"] = [tuple(e) for e in stats.get("valve_trace", [])]
                    self.stats = WorkerStats(**stats)
                self._stats_in.set()
        self._stats_in.set()
        self._messages.close()


def _shm_dir() -> str | None:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


# ====================================================================== the child
def _child(block_fd: int, wake_fd: int, msg_fd: int, config: dict) -> None:
    """Wait for go, connect, exchange every period (and at once on a command change) until
    told to stop, the link is lost or the parent is gone."""
    from .worker import IoWorker

    out = os.fdopen(msg_fd, "w", encoding="utf-8", buffering=1)

    def send(kind: str, **payload) -> None:
        try:
            out.write(json.dumps({"kind": kind, **payload}) + "\n")
        except (BrokenPipeError, OSError, ValueError):
            pass

    handler = _PipeLog(send)
    for name in ("pymodbus", "drivers.modbus_plc"):
        logger = logging.getLogger(name)
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False
    names = config["commands"]
    regmap = RegisterMap.model_validate(config["map"])
    fb_names = list(regmap.feedback_points())
    lay = _Layout(len(names), len(fb_names))
    _mm, b = _map_block(block_fd, lay.size)
    parent = int(config["parent"])
    _raise_priority()

    def wait(timeout: float) -> bytes:
        ready, _, _ = select.select([wake_fd], [], [], max(timeout, 0.0))
        if not ready:
            return b""
        try:
            return os.read(wake_fd, 4096)
        except BlockingIOError:
            return b""

    os.set_blocking(wake_fd, False)
    while not b[_GO] and not b[_STOP]:
        wait(0.05)
        if os.getppid() != parent:
            return
    if b[_STOP]:
        send("stats", stats={})
        return
    period_s = float(config["period_s"])
    link = Link(LinkOptions.model_validate(config["link"]), regmap)
    try:
        link.connect()
    except LinkLost as exc:
        b[_LOST] = 1.0
        send("lost", text=str(exc))
        send("stats", stats={})
        return
    w = IoWorker(link, regmap, period_s, watchdog_s=config["watchdog_s"])
    seen_cmd = -1.0
    error_sent = False

    def sync_commands() -> None:
        nonlocal seen_cmd
        seq = b[_CMD_SEQ]
        if seq == seen_cmd:
            return
        seen_cmd = seq
        for i, name in enumerate(names):
            raw = b[lay.cmd + i]
            if math.isnan(raw):
                continue
            value = bool(raw) if w.commands[name].type == "bool" else raw
            if w.desired[name] != value:
                w.desired[name] = value
                if b[lay.changed + i]:
                    w._changed_at[name] = b[lay.changed + i]

    def publish() -> None:
        snap = w.snapshot
        b[_FB_SEQ] += 1.0  # odd: being written
        for i, name in enumerate(fb_names):
            v = snap.values.get(name)
            b[lay.fb + i] = math.nan if v is None else float(v)
        b[_FB_STAMP] = snap.stamp
        b[_FB_SEQ] += 1.0
        for i, name in enumerate(names):
            if name in w.acked:
                b[lay.acked + i] = float(w.acked[name])
        b[_EXCHANGES] = w.stats.exchanges

    w.stats.started_at = time.perf_counter()
    next_t = time.perf_counter()
    try:
        while not b[_STOP]:
            if os.getppid() != parent:
                break  # the stack died: no heartbeat any more, the PLC watchdog acts
            sync_commands()
            w.hold_heartbeat = bool(b[_HOLD_HB])
            started = time.perf_counter()
            ok = w.exchange(started)
            if ok:
                publish()
            if w.error and not error_sent:
                send("error", text=w.error)
                error_sent = True
            if not ok:
                b[_LOST] = 1.0
                send("lost", text=link.lost or "link to the PLC lost")
                break
            now = time.perf_counter()
            if now - started > period_s:
                w.stats.overruns += 1
            next_t += period_s
            if next_t < now:  # late: restart the schedule, never catch up in a burst
                next_t = now
            if b"r" in wait(next_t - time.perf_counter()):
                send("stats", stats=asdict(w.stats))
    finally:
        w.stats.stopped_at = time.perf_counter()
        link.close()
        send("stats", stats=asdict(w.stats))
        out.close()


def _raise_priority() -> None:
    """SCHED_FIFO just below the control loop's where the OS allows it."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(45))
    except (AttributeError, OSError):
        pass


class _PipeLog(logging.Handler):
    """The child's log records, sent to the parent's loggers."""

    def __init__(self, send):
        super().__init__(logging.INFO)
        self._send = send

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._send("log", level=record.levelno, text=f"{record.name}: {record.getMessage()}")
        except Exception:
            pass


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="the modbus-plc I/O worker process (internal)")
    ap.add_argument("--block", type=int, required=True)
    ap.add_argument("--wake", type=int, required=True)
    ap.add_argument("--messages", type=int, required=True)
    args = ap.parse_args(argv)
    _child(args.block, args.wake, args.messages, json.loads(sys.stdin.read()))


if __name__ == "__main__":
    main()
