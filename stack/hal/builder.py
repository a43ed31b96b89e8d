"""The one cell builder: driver entries -> backend(s) -> configured -> active, and the one
end of a program, whatever ended it.

``spraystack run``, every ``deploy`` stage and the virtual cell open their cell here, so a
cell is always brought up in the same order (valve and I/O first, the arm last) and always
ends the same way: deactivated (valve closed, air off, drives disabled and back to NMT
pre-operational) before it is closed. Simulated devices hosted in this process
(:class:`stack.hal.simulated.SimulationHost`) are started before the cell is configured,
stepped after each cycle in lock-step, let run free for the end of the program and closed
after the cell.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from stack.errors import NotReady
from stack.hal.interfaces import CellBackend, DriverContext, Lifecycle
from stack.hal.registry import build_cell
from stack.hal.simulated import SimulationHost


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
    devices: dict,
    context: DriverContext,
    name: str | None = None,
    host: SimulationHost | None = None,
) -> Iterator[CellBackend]:
    """The cell configured and active for the ``with`` body; on leaving it (normally, on a
    fault, on Ctrl-C, on an exception) the program is ended and every device closed.
    ``host``: simulated devices to start first (on the cell's transports) and close last."""
    if host is not None:
        devices = host.serve(devices)  # a device on a port of its own (port 0): started first
    try:
        cell = build_cell(devices, context, name)
    except BaseException:
        if host is not None:
            host.close()
        raise
    try:
        if host is not None:
            host.start(cell)
        for step in (cell.configure, cell.activate):
            result = step()
            if not result:
                raise CellNotReady(f"cell not ready: {result.error}")
        yield cell
    finally:
        try:
            if host is not None:
                host.run_free()  # the end of the program is not cycled: devices on their clock
            end_program(cell)
        finally:
            try:
                cell.close()
            finally:
                if host is not None:
                    host.close()
