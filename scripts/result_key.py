"""What made a result file, stored inside it, so that resuming cannot mix settings.

The batch scripts resume by file: a result that exists is not run again.  Each file therefore
carries its key (the episode's config digest, seed, controller, model SHA-256, ...), and a rerun
into the same folder checks every existing file's key before anything runs.  A file made by other
settings stops the run with one line naming it, instead of being counted as done.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from world_sim.config import Config, flatten

# The in-process episode never reads the ROS stack's [runtime] section.  Keys added after results
# existed stay out of the digest while they hold the value that reproduces the earlier behaviour,
# so adding an option does not invalidate finished episodes.  A new episode key goes here with
# that value; a key whose default changes must not.
STACK_ONLY_SECTIONS = ("runtime",)
ADDED_KEYS_LEGACY_VALUE = {
    "cvt.expert_empty_cell_rule": "stay",       # issue 19
    "cvt.empty_cell_rule": "stay",              # issue 19
    "sensing.fine_map_px": 0,                   # issue 19: multi-scale perception off
}


def digest_items(cfg: Config) -> dict:
    """The config keys and values that can change an in-process episode."""
    return {k: v for k, v in flatten(cfg).items()
            if k.split(".", 1)[0] not in STACK_ONLY_SECTIONS
            and not (k in ADDED_KEYS_LEGACY_VALUE and v == ADDED_KEYS_LEGACY_VALUE[k])}


def config_digest(cfg: Config) -> str:
    """SHA-256 of the episode's config keys (sorted): the setting part of a job's key."""
    return hashlib.sha256(json.dumps(digest_items(cfg), sort_keys=True).encode()).hexdigest()


def make_key(**fields) -> str:
    """A result's key: its fields as sorted JSON (stored as the file's ``key`` array)."""
    return json.dumps(fields, sort_keys=True)


def stored_key(path: Path) -> str | None:
    """The key a result file carries; None for a file written before keys were stored."""
    try:
        with np.load(path) as z:
            return str(z["key"]) if "key" in z.files else None
    except (OSError, ValueError, KeyError) as exc:
        raise SystemExit(f"{path}: not a readable result file ({exc}); delete it to run it again") from None


def key_difference(have: str | None, want: str) -> str:
    """The fields in which two keys differ, for the error line."""
    if have is None:
        return "it has no key (written before result files stored one)"
    old, new = json.loads(have), json.loads(want)
    diff = [f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k)]
    return "; ".join(diff)


def to_run(keys: dict, what: str) -> list:
    """The jobs of ``keys`` ({job: (path, key)}) still to run.  A file that exists with another key
    stops the run before anything starts (``what`` names the output folder's flag)."""
    todo = []
    for job, (path, key) in keys.items():
        if not Path(path).exists():
            todo.append(job)
            continue
        have = stored_key(path)
        if have != key:
            raise SystemExit(f"{path} was made with other settings ({key_difference(have, key)}): "
                             f"use another {what}, or delete the file to run it again")
    return todo
