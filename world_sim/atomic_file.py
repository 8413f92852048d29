"""Summaries and state files written so that a reader (or a kill) never sees half a file, and the
one check of an output folder that every runner makes before it writes anything."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def folder_problem(out: Path) -> str | None:
    """Why ``out`` cannot be (made) a folder to write in, or None: a file, under a file, not writable."""
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        return f"'{out}' is a file, not a folder"
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"'{out}' lies under '{parent}', which is a file"
    try:          # a real write: access() says yes to root even on a read-only file system
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        return f"'{parent}' is not writable: cannot create a file there ({exc.strerror})"
    return None


def write_json_atomic(path: Path, data: dict, indent: int | None = 2) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent))
    os.replace(tmp, path)


def write_file_atomic(path: Path, write) -> None:
    """``write(f)`` on a binary file object, so that a kill or an interrupt never leaves half a file
    under a name a reader looks for: the partial file is hidden, ends in ``.partial`` and is removed
    if the write fails; it is renamed to ``path`` once whole."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_npz_atomic(path: Path, **arrays) -> None:
    """``np.savez`` through ``write_file_atomic`` (a file object: savez would append ".npz" to a bare name)."""
    write_file_atomic(path, lambda f: np.savez(f, **arrays))
