"""``executor:`` of the cell scenario: the one home of the executor's limits.

The following error and the start tolerance are written in degrees (what a commissioning
engineer reads off a drive's display); the executor reads radians through the properties.
"""

from __future__ import annotations

import math
from enum import StrEnum

from pydantic import Field

from stack.options import Options


class StopMode(StrEnum):
    RAMP = "ramp"  # decelerate to a halt at the joints' acceleration limits
    HOLD = "hold"  # hold the measured position


class ExecutorOptions(Options):
    # Upper bounds: beyond them the check is as good as off. A 30 deg following-error window
    # lets the arm swing well off its path (drives use a few degrees); a start 5 deg off is a
    # set-point jump, not a start tolerance; 50 missed periods (0.2 s at 4 ms) is blind
    # streaming, not a watchdog.
    following_error_deg: float = Field(3.0, gt=0, le=30)  # per joint, |commanded - measured|
    start_tolerance_deg: float = Field(0.5, gt=0, le=5)  # the arm this close to the 1st sample
    approach: bool = False  # if not close: move there slowly instead of refusing
    approach_speed_fraction: float = Field(0.1, gt=0, le=1)  # of each joint's velocity limit
    stop_mode: StopMode = StopMode.RAMP
    disable_on_stop: bool = True
    watchdog_periods: float = Field(2.0, ge=1, le=50)  # real time: this late = a missed cycle
    # the valve must report the commanded state within the valve's own delay plus this margin
    valve_confirm_margin_s: float = Field(0.15, gt=0, le=2)
    # on a stop, wait at least this long for the valve to report closed
    valve_close_timeout_min_s: float = Field(0.5, gt=0, le=10)
    setpoint_jump_factor: float = Field(1.5, ge=1, le=10)  # a step > factor v_max T is a jump
    stall_timeout_s: float = Field(5.0, gt=0, le=600)  # one backend cycle this long is a hang
    check_robot: bool = True  # refuse a trajectory planned for another robot
    limit_margin_rad: float = Field(1e-3, ge=0, le=0.1)
    enable_timeout_s: float = Field(1.0, gt=0, le=60)  # drives must confirm enabled within
    disable_timeout_s: float = Field(1.0, gt=0, le=60)  # ... and disabled within

    @property
    def following_error_rad(self) -> float:
        return math.radians(self.following_error_deg)

    @property
    def start_tolerance_rad(self) -> float:
        return math.radians(self.start_tolerance_deg)

    def valve_confirm_timeout_s(self, open_delay_s: float, close_delay_s: float) -> float:
        """How long the valve may take to report a command: its slower delay + the margin."""
        return max(open_delay_s, close_delay_s) + self.valve_confirm_margin_s

    def valve_close_timeout_s(self, close_delay_s: float) -> float:
        """How long a stop waits for the valve to report closed."""
        return max(self.valve_close_timeout_min_s, close_delay_s + self.valve_confirm_margin_s)
