"""The I/O worker: the only thread that talks to the PLC during a run.

Each exchange writes the commands that changed since the PLC last took them (the valve first),
writes the next heartbeat count, then reads every feedback block, and publishes one immutable
:class:`Snapshot`. The control loop never waits on it: it sets commands (a dict write) and
reads ``worker.snapshot`` and its age.

Two pacings. ``free``: an exchange every control period of host time, and at once when a
command changes (the valve event does not wait for the next tick). ``stepped`` (lock-step
simulation against the simulated PLC): one exchange per :meth:`IoWorker.step`, stamped with
the simulated time, so the PLC sees each command at the simulated time it was sent.

A lost link (timeout, closed connection) ends the worker's requests for good: there is no
reconnect during a run (a silently re-opened link could replay a stale valve command); the
PLC's heartbeat watchdog closes the valve.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from .link import Link, LinkLost, PlcException
from .regmap import RegisterMap

log = logging.getLogger(__name__)

#: keep at most this many round-trip samples (a 4 ms run of 10 min has ~450 000 requests)
MAX_SAMPLES = 500_000


@dataclass(frozen=True)
class Snapshot:
    """Feedback values by name (engineering units), when they were read, and the first
    Modbus exception answer of that exchange, if any."""

    values: dict
    stamp: float  # host monotonic s (free) or simulated s (stepped); -inf before the first
    seq: int = 0
    error: str | None = None


@dataclass
class WorkerStats:
    round_trip_s: list[float] = field(default_factory=list)
    exchanges: int = 0
    overruns: int = 0  # free pacing: exchanges that took longer than a period
    valve_latency_s: list[float] = field(default_factory=list)  # write() → PLC took it
    started_at: float | None = None
    stopped_at: float | None = None
    # the valve as the link saw it: (time, "command" (the PLC took it) | "feedback", open)
    valve_trace: list[tuple[float, str, bool]] = field(default_factory=list)


class IoWorker:
    def __init__(
        self,
        link: Link,
        register_map: RegisterMap,
        period_s: float,
        stepped: bool = False,
        watchdog_s: float | None = None,
    ):
        self.link = link
        self.map = register_map
        self.period_s = float(period_s)
        self.stepped = stepped
        self.watchdog_s = watchdog_s
        self.commands = register_map.command_points()
        names = [n for n in self.commands if n != "heartbeat"]
        names.sort(key=lambda n: n != "valve_open")  # the valve first (a close never waits)
        self._order = names
        self.blocks = register_map.read_blocks()
        self.feedback = register_map.feedback_points()
        # bits start False (valve closed, air off); values unset until the stack sets them
        self.desired: dict[str, float | bool | None] = {
            n: (False if self.commands[n].type == "bool" else None) for n in names
        }
        self.acked: dict[str, float | bool] = {}
        self._changed_at: dict[str, float] = {}
        self.heartbeat = 0
        self.snapshot = Snapshot({}, float("-inf"))
        self.error: str | None = None  # the first exception answer / encoding problem
        self.stats = WorkerStats()
        self._kick = threading.Event()
        self._done = threading.Event()
        self._stop = threading.Event()
        self._step_t = 0.0
        self._thread: threading.Thread | None = None
        self._hb_point = register_map.commands.heartbeat
        self.hold_heartbeat = False  # fail-safe: no heartbeat, the PLC watchdog closes the valve

    # ------------------------------------------------------------------ control-loop side
    def set_command(self, name: str, value) -> None:
        """Non-blocking: the next exchange sends it (free pacing: at once)."""
        if name not in self.desired:
            raise KeyError(f"{name} is not a mapped command")
        if self.desired[name] != value:
            self.desired[name] = value
            self._changed_at[name] = time.perf_counter()
            if not self.stepped:
                self._kick.set()

    def hold_heartbeat_now(self) -> None:
        """Fail-safe: stop the heartbeat (the PLC watchdog then closes the valve)."""
        self.hold_heartbeat = True
        self._kick.set()

    def acked_value(self, name: str, default=None):
        """The value the PLC last took for command ``name``."""
        return self.acked.get(name, default)

    @property
    def lost(self) -> str | None:
        return self.link.lost

    def step(self, t: float, wait_s: float) -> bool:
        """Stepped pacing: run one exchange stamped ``t``; wait for it up to ``wait_s``
        (host seconds). False if it did not finish (the snapshot then ages)."""
        self._done.clear()
        self._step_t = t
        self._kick.set()
        return self._done.wait(wait_s)

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self.stats.started_at = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="modbus-io", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        self._kick.set()
        thread.join(timeout_s)
        self.stats.stopped_at = time.perf_counter()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            if self.stepped:
                self._kick.wait()
                self._kick.clear()
                if self._stop.is_set():
                    break
                ok = self.exchange(self._step_t)
                self._done.set()
            else:
                started = time.perf_counter()
                ok = self.exchange(started)
                now = time.perf_counter()
                if now - started > self.period_s:
                    self.stats.overruns += 1
                next_t += self.period_s
                if next_t < now:  # late: restart the schedule, never catch up in a burst
                    next_t = now
                self._kick.wait(max(next_t - now, 0.0))
                self._kick.clear()
            if not ok:
                break
        self._done.set()

    # ------------------------------------------------------------------ one exchange
    def exchange(self, stamp: float) -> bool:
        """Commands that changed, the heartbeat, every feedback block. False once the link
        is lost (the worker then stops)."""
        link, stats = self.link, self.stats
        error = None
        order = self._order
        if self.desired.get("valve_open") and self.acked.get("valve_open") is not True:
            order = order[1:] + order[:1]  # opening: set-points and air first, the valve last
        try:
            for name in order:
                value = self.desired[name]
                if value is None or name in self.acked and self.acked[name] == value:
                    continue
                p = self.commands[name]
                try:
                    raw = p.encode(value)
                except ValueError as exc:
                    error = error or f"commands.{name}: {exc}"
                    continue
                try:
                    self._timed(link.write_point, f"commands.{name}", p, raw)
                except PlcException as exc:
                    error = error or str(exc)
                    continue
                self.acked[name] = value
                changed = self._changed_at.pop(name, None)
                if name == "valve_open":
                    self.stats.valve_trace.append((self._now(stamp), "command", bool(value)))
                    if changed is not None:
                        stats.valve_latency_s.append(time.perf_counter() - changed)
            if not self.hold_heartbeat:
                self.heartbeat = (self.heartbeat + 1) & 0xFFFF
                try:
                    self._timed(
                        link.write_point,
                        "commands.heartbeat",
                        self._hb_point,
                        self._hb_point.encode(self.heartbeat),
                    )
                except PlcException as exc:
                    error = error or str(exc)
            values = dict(self.snapshot.values)
            complete = True
            for block in self.blocks:
                try:
                    raw = self._timed(link.read_block, block)
                except PlcException as exc:
                    error, complete = error or str(exc), False
                    continue
                for name in block.names:
                    p = self.feedback[name]
                    off = p.address - block.address
                    values[name] = p.decode(
                        raw[off] if p.type == "bool" else raw[off : off + p.width]
                    )
        except LinkLost as exc:
            wd = f"{self.watchdog_s * 1e3:.0f} ms" if self.watchdog_s else "its configured time"
            log.error(
                "modbus-plc: link to the PLC lost (%s); the stack cannot command the valve any "
                "more and relies on the PLC heartbeat watchdog (%s) to close it",
                exc,
                wd,
            )
            return False
        stats.exchanges += 1
        if error and self.error is None:
            self.error = error
        stamp_now = self._now(stamp)
        old = self.snapshot
        if (
            complete
            and "valve_open" in values
            and values["valve_open"] != old.values.get("valve_open", False)
        ):
            self.stats.valve_trace.append((stamp_now, "feedback", bool(values["valve_open"])))
        self.snapshot = Snapshot(
            values,
            stamp_now if complete else old.stamp,
            old.seq + 1,
            error,
        )
        return True

    def _now(self, stamp: float) -> float:
        return stamp if self.stepped else time.perf_counter()

    def _timed(self, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        if len(self.stats.round_trip_s) < MAX_SAMPLES:
            self.stats.round_trip_s.append(time.perf_counter() - t0)
        return out
