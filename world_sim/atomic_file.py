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


def write_npz_atomic(path: Path, **arrays) -> None:
    """``np.savez`` that a kill or an interrupt never leaves half-written under a name a reader globs:
    the partial file is hidden and ends in ``.partial`` (not ``.npz``), and is removed if the write fails."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        with open(tmp, "wb") as f:          # a file object: savez would append ".npz" to a bare name
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
