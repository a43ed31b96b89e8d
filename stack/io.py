"""Atomic file writes: a reader never sees a half-written file under the final name."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from stack.errors import ConfigError


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_text(path: str | Path, what: str) -> str:
    """A text file's contents; one-line ConfigError naming the file when it is missing or
    unreadable (``what`` says what the file is for: "config file", "stripe file")."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc})") from None


def write_stream_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """``write(fileobj)`` into a temp file beside ``path``, synced to disk, then renamed."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: str | Path, data: object) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def save_figure_atomic(path: str | Path, save: Callable[[Path, str], None]) -> None:
    """``save(tmp_path)`` writes the picture (e.g. ``fig.savefig``) in the format of ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fmt = path.suffix.lstrip(".") or "png"
        save(tmp, fmt)


def shipped_dir(name: str) -> Path:
    """A data folder shipped beside the ``stack`` package (``robots``, ``sim_configs``): the
    checkout's, or the wheel's in site-packages. Found by path, never imported by its generic
    name, so a user's own ``robots/`` folder in the working directory cannot shadow it."""
    root = Path(__file__).resolve().parent.parent
    path = root / name
    if not path.is_dir():
        raise ConfigError(f"spray-stack's {name}/ folder is missing beside {root / 'stack'}")
    return path
