"""Errors a user can act on. The CLI prints them as one line and exits 2."""


class SprayStackError(Exception):
    """Base class: the message names what is wrong and where."""


class ConfigError(SprayStackError):
    """A config value, CLI option or input file is invalid."""


class MeshError(SprayStackError):
    """A workpiece mesh cannot be used as given."""


class PlanningError(SprayStackError):
    """A stage cannot produce a valid result for valid inputs (e.g. unreachable pose)."""


class Note(UserWarning):
    """Something the user should know about their input that changes no result they asked
    for (a guessed unit, a mended URDF): the CLI prints each once as a ``note:`` line."""
