"""The one model of a solenoid spray valve (open / close delays, stuck needles, power, a
position monitor), shared by every simulated valve: the Drake-simulated cell, the fake
driver and the simulated PLC. A device model, not a driver: it knows no bus."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ValveModel:
    """A solenoid spray valve: paint flows ``open_delay_s`` after an open command takes
    effect and stops ``close_delay_s`` after a close. A command that reverses a pending
    change before it completes cancels it (the needle had not moved yet).

    ``stuck_closed``: the valve ignores open commands (still closes); ``stuck_open``: the
    needle does not close once open (still opens). ``power``: False while
    the E-stop chain has de-energised the solenoid (the valve closes whatever the command).
    ``monitor_margin_s``: the valve's position feedback raises a fault when the needle is not
    where the command wants it ``delay + margin`` after the command (None = no feedback).
    """

    open_delay_s: float
    close_delay_s: float
    monitor_margin_s: float | None = 0.1
    commanded: bool = False
    flowing: bool = False
    stuck_closed: bool = False
    stuck_open: bool = False
    power: bool = True
    flow_setpoint: float | None = None
    atomising_air_setpoint: float | None = None
    fault: str | None = None
    _target: bool = False  # what the solenoid is driven to (command AND power)
    _since_s: float = 0.0  # when the solenoid got its current drive
    _flip_at_s: float | None = None

    def command(self, open_: bool, t: float) -> None:
        """A valve command taking effect at simulated time ``t``."""
        self.commanded = bool(open_)
        self._drive(t)

    def set_power(self, on: bool, t: float) -> None:
        self.power = bool(on)
        self._drive(t)

    def _drive(self, t: float) -> None:
        target = self.commanded and self.power
        if target == self._target:
            return
        self._target = target
        self._since_s = t
        if target == self.flowing:
            self._flip_at_s = None  # reversed before the needle moved
        else:
            self._flip_at_s = t + (self.open_delay_s if target else self.close_delay_s)

    def update(self, t: float) -> None:
        """Advance the needle to time ``t`` and run the position monitor."""
        if self._flip_at_s is not None and t >= self._flip_at_s - 1e-12:
            stuck = self.stuck_closed if self._target else self.stuck_open
            if not stuck:
                self.flowing = self._target
                self._flip_at_s = None
        if self.monitor_margin_s is None or self.fault is not None:
            return
        if self._target != self.flowing:
            delay = self.open_delay_s if self._target else self.close_delay_s
            late = t - self._since_s
            if late > delay + self.monitor_margin_s + 1e-9:
                word = "open" if self._target else "closed"
                self.fault = (
                    f"spray valve not {word} {late:.3f} s after the command "
                    f"(expected within {delay:.3f} s)"
                )

    def shut(self, t: float) -> None:
        """Closed at once, as a valve without drive (power cut, fail-safe): no delay."""
        self.command(False, t)
        self.flowing = False
        self._flip_at_s = None

    def reset(self) -> None:
        self.fault = None
