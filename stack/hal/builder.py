"""The one cell builder: driver entries -> backend(s) -> configured -> active, and the one
end of a program, whatever ended it.

``spraystack run``, every ``deploy`` stage and the virtual cell open their cell here, so a
cell is always brought up in the same order (valve and I/O first, the arm last) and always
ends the same way: deactivated (valve closed, air off, drives disabled) before it is closed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from stack.errors import NotReady
from stack.hal.interfaces import CellBackend, DriverContext, Lifecycle
from stack.hal.registry import build_cell


class CellNotReady(NotReady):
    """A device refused to configure or activate: nothing moved."""


def end_program(cell: CellBackend) -> str | None:
    """Bring an active cell back to INACTIVE (each driver's deactivate: the valve closed, the
    air off, the drives disabled); the problem text when a device could not confirm it."""
    if cell.state is not Lifecycle.ACTIVE:
        return None
    result = cell.deactivate()
    return None if result else result.error


@contextlib.contextmanager
def active_cell(
    devices: dict, context: DriverContext, name: str | None = None
) -> Iterator[CellBackend]:
    """The cell configured and active for the ``with`` body; on leaving it (normally, on a
    fault, on Ctrl-C) the program is ended and every device closed."""
    cell = build_cell(devices, context, name)
    try:
        for step in (cell.configure, cell.activate):
            result = step()
            if not result:
                raise CellNotReady(f"cell not ready: {result.error}")
        yield cell
    finally:
        try:
            end_program(cell)
        finally:
            cell.close()
