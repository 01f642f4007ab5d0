"""Small shared helpers: argument checks, atomic file writes and staged output folders."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np


def is_count(value, low: int = 0) -> bool:
    """Whether ``value`` is an integer (Python's or numpy's, not a bool) of at least ``low``."""
    number = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    return bool(number and value >= low)


@contextlib.contextmanager
def progress_bar(total: float, desc: str, enabled: bool = True, unit: str = "run") -> Iterator:
    """A tqdm progress bar for the block (closed on leaving it), or None when not ``enabled``
    (or tqdm cannot be imported)."""
    bar = None
    if enabled:
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass
        else:
            bar = tqdm(total=total, unit=unit, desc=desc)
    try:
        yield bar
    finally:
        if bar is not None:
            bar.close()


def _umask_mode() -> int:
    """The mode a plain ``open()`` would give a new file (0o666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write ``path`` atomically: ``write(f)`` fills a temporary file in the same folder (``f``
    open for writing bytes), which then replaces ``path`` (``os.replace``).

    The folder is made if needed; the file gets the mode a plain ``open()`` would give. If
    ``write`` (or anything after it) fails, the temporary file is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, _umask_mode())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`)."""
    data = text.encode("utf-8")
    atomic_write(path, lambda f: f.write(data))


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (numpy scalars and arrays converted)."""

    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o)}")

    atomic_write_text(path, json.dumps(data, indent=2, default=default) + "\n")


def write_npz(path: Path, **arrays) -> None:
    """Write a compressed NPZ atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


@contextlib.contextmanager
def staged_output(out_dir: Path, replace: bool = True) -> Iterator[Path]:
    """A staging folder that becomes ``out_dir`` only if the block succeeds.

    With ``replace`` (commands that own their folder: ``solve``, ``simulate``, ``fit-lambda``)
    the new folder replaces the old one whole, so no file of an earlier run is left beside the
    new outputs describing something else; otherwise (``verify``, which adds to a plan folder)
    the staged files are moved in, replacing their namesakes. On an exception the staging folder
    is removed and ``out_dir`` is left as it was, so a failed command never leaves half its
    outputs behind.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.staging-"))
    try:
        yield stage
        if replace and out_dir.exists():
            if not out_dir.is_dir():
                raise NotADirectoryError(f"{out_dir} is not a folder")
            old = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.old-"))
            os.replace(out_dir, old / out_dir.name)
            os.replace(stage, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        elif replace:
            os.replace(stage, out_dir)
        else:
            out_dir.mkdir(parents=True, exist_ok=True)
            for item in stage.iterdir():
                os.replace(item, out_dir / item.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
