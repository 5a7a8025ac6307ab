"""Atomic file writes: a file is either its old self or complete, never half written.

Every output of the package (checkpoints, episode files, summaries, tables, plots) is written to a
temporary file in the target's folder, flushed to disk and renamed onto the target with
``os.replace`` (atomic on POSIX and Windows within one file system). An exception while writing
removes the temporary file and leaves the target untouched.

    with atomic_path("out/plot.png") as tmp:   # tmp keeps the suffix: savefig picks the format
        fig.savefig(tmp)
    atomic_write_text("out/table.md", text)
    atomic_write_json("out/summary.json", summary)

This module is the package's lowest layer (it imports nothing of the project), so the simulator,
the learning code, the controllers and the scripts all share it.
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_write_json"]


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int | None = 0o644,
                tmp: str | os.PathLike | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on a clean exit it is fsynced, given
    permissions ``mode`` and renamed onto ``path``; on an exception it is deleted. The parent
    folder is created if missing.

    ``tmp``: a temporary name of the caller's choosing instead of a fresh unique one (e.g. the
    ``ep00042.h5.tmp`` that collectors and loaders recognise); the caller creates that file.
    ``mode=None`` leaves the temporary file's permissions as they are."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tmp is None:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=path.stem + ".", suffix=".tmp" + path.suffix)
        os.close(fd)
        tmp = name
    tmp = Path(tmp)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)  # mkstemp makes 0600; outputs (shipped weights too) are world-readable
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_json(path: str | os.PathLike, data: Any, indent: int = 2) -> Path:
    """``json.dumps(data)`` (numpy scalars and other numbers through ``float``) written atomically."""
    return atomic_write_text(path, json.dumps(data, indent=indent, default=float))
