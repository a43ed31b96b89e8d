"""How a deploy stage and each of its steps ended: the exit codes a PLC or an MES reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stack.errors import Exit, SprayStackError


class StageFailed(SprayStackError):
    """A stage ended before its steps, with the exit code that says why."""

    def __init__(self, code: Exit, text: str):
        super().__init__(text)
        self.code = code


@dataclass
class StepResult:
    """One executor run of a stage (a move, the program, a valve test) and how it ended."""

    name: str
    summary: object  # stack.hal.executor.RunSummary; None when refused at preflight
    out: Path
    started: bool
    extra: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> Exit:
        return Exit.of_program(self.summary) if self.started else Exit.NOT_READY

    def to_json(self) -> dict:
        s = self.summary
        return {
            "step": self.name,
            "dir": str(self.out),
            "exit_code": int(self.exit_code),
            "result": self.exit_code.name,
            "completed": bool(s.completed) if s else False,
            "stop_reason": s.stop_reason if s else self.extra.get("refused"),
            "faults": list(s.faults) if s else [],
            "final_valve_open": bool(s.final_valve_open) if s else None,
            "final_arm_enabled": bool(s.final_arm_enabled) if s else None,
            "cycles": s.cycles if s else 0,
            "valve_commanded_open_s": s.valve_commanded_open_s if s else 0.0,
            "valve_reported_open_s": s.valve_reported_open_s if s else 0.0,
            "valve_planned_open_s": s.valve_planned_open_s if s else 0.0,
            "max_following_error_rad": list(s.max_following_error_rad) if s else [],
            "late_cycles": s.late_cycles if s else 0,
            **self.extra,
        }

    def line(self) -> str:
        """One line for the terminal."""
        s = self.summary
        if s is None:
            return f"{self.name:22s} REFUSED: {self.extra.get('refused')}"
        state = "completed" if s.completed else f"SAFE STOP: {s.stop_reason}"
        extra = ""
        if "max_tcp_speed_mm_s" in self.extra:
            extra = f", TCP ≤ {self.extra['max_tcp_speed_mm_s']:.0f} mm/s"
        return (f"{self.name:22s} {state} ({s.cycles} cycles, {s.duration_s:.1f} s{extra}, "
                f"valve open {s.valve_reported_open_s:.2f} s reported) → exit "
                f"{int(self.exit_code)} {self.exit_code.name}")  # fmt: skip


def first_failure(steps: list[StepResult]) -> Exit:
    """The exit code of a list of steps: the first that did not end OK."""
    return next((s.exit_code for s in steps if s.exit_code != Exit.OK), Exit.OK)
