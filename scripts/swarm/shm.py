"""Fast DDS shared memory: find and remove the segments a run left behind, and only those.

A segment is ours to remove only if it appeared since the run began (``snapshot`` before) and no
live process maps it (``/proc/*/maps``): other runs on this host use DDS at the same time, and
``fastdds shm clean`` or a diff of /dev/shm would count or remove their live segments.  A segment's
lock files (``<seg>_el``, ``<seg>_sl``, never mapped) and its semaphore (``sem.<seg>_mutex``) go with it.
"""
from __future__ import annotations

import glob
import os
import re
from pathlib import Path

SHM = "/dev/shm"
PREFIX = "fastrtps_"
LOCK_SUFFIXES = ("_el", "_sl")


def snapshot(prefix: str = PREFIX) -> set[str]:
    """Names of the Fast DDS files in /dev/shm now."""
    return {os.path.basename(p) for p in glob.glob(f"{SHM}/{prefix}*") + glob.glob(f"{SHM}/sem.{prefix}*")}


def mapped(prefix: str = PREFIX) -> set[str]:
    """Segments some live process maps."""
    out = set()
    pattern = re.compile(rf"{SHM}/({re.escape(prefix)}\S+)")
    for maps in glob.glob("/proc/[0-9]*/maps"):
        try:
            out.update(pattern.findall(Path(maps).read_text()))
        except OSError:
            pass
    return out


def unmapped_new(before: set[str], prefix: str = PREFIX) -> set[str]:
    """Segments (not their lock files) created since ``before`` that no live process maps."""
    new = {n for n in snapshot(prefix) - before if n.startswith(prefix) and not n.endswith(LOCK_SUFFIXES)}
    return new - mapped(prefix)


def _with_companions(segments) -> list[str]:
    return [name for seg in sorted(segments)
            for name in [seg] + [seg + s for s in LOCK_SUFFIXES] + [f"sem.{seg}_mutex"]]


def _unlink(names) -> list[str]:
    removed = []
    for name in names:
        try:
            os.unlink(os.path.join(SHM, name))
            removed.append(name)
        except FileNotFoundError:
            pass
    return removed


def clean(before: set[str], prefix: str = PREFIX) -> list[str]:
    """Remove the unmapped new segments with their lock files and semaphores; returns what was removed."""
    fresh = snapshot(prefix) - before
    return _unlink(n for n in _with_companions(unmapped_new(before, prefix)) if n in fresh)


def remove(segments) -> list[str]:
    """Remove these segments (names in /dev/shm) with their lock files and semaphores, e.g. those of a
    process known to be dead; returns what was removed."""
    return _unlink(_with_companions(segments))
