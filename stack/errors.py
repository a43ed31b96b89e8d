"""Errors a user can act on, and the exit codes every command answers with.

The CLI prints an error as one line and exits with its :attr:`~SprayStackError.exit_code`
(2 unless the error says otherwise); the table is :class:`Exit` (README, "Exit codes")."""

from enum import IntEnum


class Exit(IntEnum):
    """The exit codes of every `spraystack` command. `deploy serve` also writes them to the
    PLC as each program's result: a PLC or an MES reads them, so one code means one thing."""

    OK = 0  # done as asked (a program: completed, valve confirmed closed, drives disabled)
    SAFE_STOP = 1  # a fault mid-program: safe stop done (valve shut, drives halted)
    REFUSED = 2  # bad input (config, arguments, files) or a request that cannot be met
    NOT_READY = 3  # the cell refused before anything moved (a device, E-stop, the arm's pose)
    INTERRUPTED = 4  # a program stopped by SIGINT / SIGTERM: safe stop done
    UNSAFE_END = 5  # the stop could not be confirmed (valve not reported closed / drives on)
    CHECK_FAILED = 6  # `deploy check` found a ✗
    MISMATCH = 7  # `deploy dry-run`: the virtual cell's result disagrees with the plan
    NOT_FOUND = 8  # `place`: no base pose that `plan` accepts (the best try is written)
    CANCELLED = 130  # Ctrl-C before any program started (128 + SIGINT): nothing moved

    @classmethod
    def of_program(cls, summary) -> "Exit":
        """How a program that started ended (the executor's ``RunSummary``)."""
        if summary.final_valve_open or "drives still enabled after the run" in summary.faults:
            return cls.UNSAFE_END
        if summary.completed:
            return cls.OK
        reason = summary.stop_reason or ""
        if "SIGINT" in reason or "SIGTERM" in reason:
            return cls.INTERRUPTED
        return cls.SAFE_STOP


class SprayStackError(Exception):
    """Base class: the message names what is wrong and where."""

    exit_code = Exit.REFUSED


class ConfigError(SprayStackError):
    """A config value, CLI option or input file is invalid."""


class MeshError(SprayStackError):
    """A workpiece mesh cannot be used as given."""


class PlanningError(SprayStackError):
    """A stage cannot produce a valid result for valid inputs (e.g. unreachable pose)."""


class NotReady(SprayStackError):
    """The cell refused a program before anything moved (a device would not configure, an
    interlock, the arm away from the start)."""

    exit_code = Exit.NOT_READY


class Note(UserWarning):
    """Something the user should know about their input that changes no result they asked
    for (a guessed unit, a mended URDF): the CLI prints each once as a ``note:`` line."""
