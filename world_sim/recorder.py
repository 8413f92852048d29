"""The recorder's core (pure, no rclpy): validated costs and dual weights in, episode rows out.

Every message passes world_sim/bus_validation.py first: a message of another run, NaN or empty costs,
malformed weights are dropped and counted, never written.  The first valid costs per step (and
weights per update) win; a later one that disagrees is counted as ``conflicting_duplicate`` (an
identical one, e.g. a latched re-delivery, is not).  Row t is complete when the costs of step t and
the dual update that holds for step t (lockstep schedule) are in.  ``foreign_publishers`` names the
publishers on our topics that are not this run's nodes, from a list of the graph's publishers.
``EpisodeFiles`` writes the rows (episode.csv + episode.json, episode_exact.jsonl): the recorder node
and scripts/replay.py (the same core fed from a bag) share it, so both write the same bytes.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

import numpy as np

from .weights_timing import weights_for_step

from .bus_validation import (BusRules, Costs, Rejection, RejectionLog, check_costs, check_dual_weights,
                             check_world_info)
from .config import Config


@dataclass(frozen=True)
class Row:
    step: int
    costs: np.ndarray          # (M,)
    lam: np.ndarray            # (M,)
    positions_m: np.ndarray    # (N, 2)
    live: tuple[int, ...]


BEACON_CELL_TOPICS = "/swarm/beacon/cell_*"   # runtime.beacon_mode cells: one topic per cell
UNNAMED = "_NODE_NAME_UNKNOWN_"     # rmw's name for an endpoint whose node is not known (yet, or raw DDS)


def expected_publishers(num_robots: int) -> dict[str, dict[str, int]]:
    """topic -> {node: publishers}: who of this run publishes on our shared topics."""
    robots = {f"/robot_{i}/robot_node": 1 for i in range(num_robots)}
    world = {"/world_sim": 1}
    return {"/world/info": world, "/world/tick": world, "/coverage/costs": world,
            "/coverage/dual_weights": {"/dual_coordinator": 1}, "/swarm/beacon": robots, "/swarm/status": robots,
            BEACON_CELL_TOPICS: robots}


def foreign_publishers(publishers: dict[str, list[str]], expected: dict[str, dict[str, int]]) -> list[dict]:
    """``publishers``: topic -> node names (``/ns/name``), one entry per publisher.  A node that is not
    this run's, or more publishers under one of our names (a second world_sim), is foreign."""
    out = []
    for topic, names in sorted(publishers.items()):
        cell = fnmatch(topic, BEACON_CELL_TOPICS)
        want = expected.get(topic, expected.get(BEACON_CELL_TOPICS, {}) if cell else {})
        for name in sorted(set(names)):
            n = names.count(name)
            if n > want.get(name, 0):
                out.append({"node": name, "topic": topic, "publishers": n, "expected": want.get(name, 0)})
    return out


def merge_summary(launch: dict, rec: dict) -> dict:
    """Fold the recorder's summary ``rec`` into launch_summary.json's dict ``launch`` (in place; the
    launcher does it as rows come, the recorder itself when the launcher is gone)."""
    launch.update({k: rec[k] for k in ("rows_written", "last_step", "heartbeat_s", "foreign_publishers")})
    launch["recorder"] = {k: rec[k] for k in ("bad_input", "rejected")}
    return launch


class RecorderCore:
    def __init__(self, cfg: Config, run_id: int):
        self.cfg = cfg
        self.rules = BusRules.from_config(cfg, run_id)
        self.rejections = RejectionLog()
        self.info = None
        self.costs: dict[int, Costs] = {}          # pending rows
        self.seen_costs: dict[int, bytes] = {}     # every accepted step: what it said
        self.updates: dict[int, tuple[int, np.ndarray]] = {}
        self.next_step = 0
        self.foreign: dict[tuple[str, str], dict] = {}   # (node, topic) -> the most publishers seen
        self.expected = expected_publishers(cfg.robots.num_robots)
        self._unnamed_before: set = set()

    def _reject(self, source: str, r: Rejection) -> Rejection | None:
        """Count it; returns it the first time its (source, kind) is seen (the node logs it once)."""
        return r if self.rejections.add(source, r) else None

    def on_info(self, msg) -> Rejection | None:
        got = check_world_info(msg, self.rules, self.info)
        if isinstance(got, Rejection):
            return self._reject("world_info", got)
        if self.info is None:
            self.info = got
        return None

    def on_costs(self, msg) -> Rejection | None:
        got = check_costs(msg, self.rules)
        if isinstance(got, Rejection):
            return self._reject("costs", got)
        key = got.costs.tobytes() + got.positions_m.tobytes() + repr(got.live).encode()
        if got.step in self.seen_costs:
            if self.seen_costs[got.step] != key:
                return self._reject("costs", Rejection("conflicting_duplicate", f"a second, different costs "
                                                       f"message for step {got.step}: the first is kept"))
            return None
        self.seen_costs[got.step] = key
        if got.step >= self.next_step:
            self.costs[got.step] = got
        return None

    def on_weights(self, msg) -> Rejection | None:
        got = check_dual_weights(msg, self.rules)
        if isinstance(got, Rejection):
            return self._reject("dual_weights", got)
        old = self.updates.get(got.update_index)
        if old is not None:
            if not np.array_equal(old[1], got.lambdas):
                return self._reject("dual_weights", Rejection("conflicting_duplicate", f"a second, different "
                                                              f"update {got.update_index}: the first is kept"))
            return None
        self.updates[got.update_index] = (got.valid_from_step, got.lambdas)
        return None

    def rows(self) -> list[Row]:
        """The rows complete now, in step order (each returned once)."""
        out = []
        while self.info is not None and self.next_step in self.costs:
            t = self.next_step
            lam = weights_for_step(self.updates, t, self.cfg.dual.period_steps, lockstep=True)
            if lam is None:
                break
            c = self.costs.pop(t)
            out.append(Row(t, c.costs, lam, c.positions_m, c.live))
            self.next_step += 1
        return out

    def on_graph(self, publishers: dict[str, list[str]]) -> list[dict]:
        """Record the foreign publishers in this graph; returns the newly seen ones."""
        new, found = [], foreign_publishers(publishers, self.expected)
        unnamed = {(f["node"], f["topic"]) for f in found if UNNAMED in f["node"]}
        for f in found:
            key = (f["node"], f["topic"])
            if key in unnamed and key not in self._unnamed_before:
                continue        # mid-discovery, a participant's node names come a little after its endpoints
            if key not in self.foreign:
                new.append(f)
            if key not in self.foreign or f["publishers"] > self.foreign[key]["publishers"]:
                self.foreign[key] = f
        self._unnamed_before = unnamed
        return new

    @property
    def done(self) -> bool:
        return self.next_step > self.cfg.episode.num_steps

    def summary(self) -> dict:
        return {"run_id": self.rules.run_id, "rows_written": self.next_step, "last_step": self.next_step - 1,
                "bad_input": self.rejections.as_dict(), "rejected": self.rejections.total(),
                "foreign_publishers": [self.foreign[k] for k in sorted(self.foreign)]}


class EpisodeFiles:
    """The recorder's episode files in ``out``, opened once the core has the run's WorldInfo."""

    def __init__(self, out: Path, cfg: Config):
        self.out, self.cfg = Path(out), cfg
        self.log = self.exact = None

    def write(self, core: RecorderCore) -> list[Row]:
        """Open the files when the WorldInfo is in, write every row complete now; returns them."""
        from .run_log import RunLog
        info = core.info
        if info is None:
            return []
        if self.log is None:
            meta = {"controller": "ros", "seed": self.cfg.episode.seed, "runner": "ros", "run_id": info.run_id,
                    "config": self.cfg.to_dict(), "cost_ref_m2": info.cost_ref_m2,
                    "thresholds": None if info.thresholds is None else info.thresholds.tolist()}
            self.log = RunLog(self.out / "episode.csv", info.num_fields, info.num_robots, self.cfg.dynamics.dt_s, meta)
            self.exact = open(self.out / "episode_exact.jsonl", "w")
        rows = core.rows()
        for r in rows:
            self.log.write(r.step, r.costs, r.lam, r.positions_m)
            self.exact.write(json.dumps({"step": r.step, "run_id": core.rules.run_id, "costs": r.costs.tolist(),
                                         "lambda": r.lam.tolist(), "positions_m": r.positions_m.ravel().tolist(),
                                         "live": list(r.live)}) + "\n")
            self.exact.flush()
        return rows

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
            self.exact.close()
