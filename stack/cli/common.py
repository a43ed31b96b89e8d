"""Pieces several subcommands share, light to import: a subcommand's parser is built
before it knows what it will run (``spraystack batch`` starts its worker template first
thing, so nothing heavy may load before that)."""

from __future__ import annotations

import argparse
import signal
from contextlib import contextmanager

from stack.jobs.limits import MIN_IN_TOLERANCE_PERCENT


def percent(text: str) -> float:
    """An argparse type: a number in [0, 100]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value <= 100:
        raise argparse.ArgumentTypeError(f"must be in [0, 100] %, got {text}")
    return value


def add_min_in_tolerance(p: argparse.ArgumentParser, help: str) -> None:
    """--min-in-tolerance, the same for `plan` and `batch`."""
    p.add_argument(
        "--min-in-tolerance",
        type=percent,
        default=MIN_IN_TOLERANCE_PERCENT,
        metavar="PERCENT",
        help=help,
    )


@contextmanager
def interrupt_is_interrupt():
    """Ctrl-C as KeyboardInterrupt whatever it lands in: inside an extension module's import
    or a solver it can surface as another error (pybind: "ImportError: initialization
    failed"); the CLI then answers with its one "interrupted" line and exit 130."""
    hit = []
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler:  # ignored or handled by someone else
        yield
        return

    def on_sigint(signum, frame):
        hit.append(signum)
        signal.default_int_handler(signum, frame)

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    except KeyboardInterrupt:
        _close_progress_bars()
        raise
    except BaseException as exc:
        if hit:
            _close_progress_bars()
            raise KeyboardInterrupt from exc
        raise
    finally:
        signal.signal(signal.SIGINT, previous)


def _close_progress_bars() -> None:
    """Close open tqdm bars now: one closed later clears the line the CLI's message is on."""
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()
