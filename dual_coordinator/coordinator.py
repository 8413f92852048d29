"""The dual coordinator's pure core (no rclpy): validated inputs in, lambda updates out.

``DualFeed`` is the lambda timing, shared with the in-process ``Episode``: the dual sees the costs
J(t) of the states t >= 1 strictly in step order, and the update made after the costs of step kT
holds from step kT on (``DualState.observe``).  A gap waits for the missing step; a re-delivered
step is ignored; a second, different cost vector for a step already seen is ``conflicting``
(the first valid one wins, so a forger cannot rewrite lambda after the fact).

``DualCore`` is the coordinator node's logic: WorldInfo and CoverageCosts through
``world_sim.bus_validation`` (run id bound at the first valid WorldInfo when started by hand),
resume from a saved update, and the summary counts.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from world_sim.bus_validation import BusRules, Info, Rejection, RejectionLog, check_costs, check_world_info
from world_sim.config import Config
from world_sim.effects import LogLine

from .dual import DualState

NEW, REPEAT, CONFLICT, IGNORED = "new", "repeat", "conflicting", "ignored"


@dataclass(frozen=True)
class Update:
    """One published lambda: update ``index`` holds from ``valid_from_step``."""
    index: int
    valid_from_step: int
    field_weights: np.ndarray      # every field's weight in phi_lambda
    lam: np.ndarray                # the dual variables
    slack: np.ndarray


class DualFeed:
    """Costs of steps 1, 2, ... into ``DualState`` in order; see the module docstring."""

    def __init__(self, dual: DualState, last_step: int = 0):
        self.dual = dual
        self.last_step = last_step            # the last step the dual has seen
        self.pending: dict[int, np.ndarray] = {}
        self.seen: dict[int, np.ndarray] = {}   # step -> the costs taken for it (first valid wins)

    def offer(self, step: int, costs: np.ndarray) -> tuple[str, list[Update]]:
        """(NEW | REPEAT | CONFLICT | IGNORED, the updates this made).  Step 0 is IGNORED: J(0) only
        fixes J_ref."""
        if step == 0:
            return IGNORED, []
        first = self.seen.get(step)
        if first is not None:
            return (REPEAT if np.array_equal(first, costs) else CONFLICT), []
        if step <= self.last_step:
            return REPEAT, []                  # seen before a restart: its values are in lambda already
        self.seen[step] = self.pending[step] = np.array(costs, np.float64, copy=True)
        return NEW, self.drain()

    def drain(self) -> list[Update]:
        out = []
        while self.last_step + 1 in self.pending:
            step = self.last_step + 1
            self.last_step = step
            if self.dual.observe(step, self.pending.pop(step)):
                out.append(self.current(step))
        return out

    def current(self, valid_from_step: int) -> Update:
        d = self.dual
        return Update(d.updates, valid_from_step, d.field_weights(), d.lam.copy(), d.slack.copy())


class DualCore:
    """The coordinator's state.  ``on_info`` / ``on_costs`` take the raw messages and return the
    updates to publish; nothing they are given raises."""

    def __init__(self, cfg: Config, resume_from: dict | None = None):
        self.cfg = cfg
        self.rules = BusRules.from_config(cfg)
        self.resume_from = resume_from
        self.info: Info | None = None
        self.feed: DualFeed | None = None
        self.rejections = RejectionLog()
        self.logs: list[LogLine] = []              # for the node to log, then clear
        self.unbound: list = []               # costs that came before the run id was bound
        self.last_update: Update | None = None

    @property
    def run_id(self) -> int:
        return self.rules.run_id

    def _reject(self, source: str, rejection: Rejection) -> None:
        if (line := self.rejections.note(source, rejection)) is not None:     # once per (source, kind)
            self.logs.append(LogLine("error", line))

    def on_info(self, msg) -> list[Update]:
        info = check_world_info(msg, self.rules, self.info)
        if isinstance(info, Rejection):
            self._reject("world_info", info)
            return []
        if self.info is not None:           # the same WorldInfo again (latched re-delivery)
            return []
        try:
            dual = DualState(self.cfg, info.num_fields, info.thresholds, self.cfg.dual.formulation)
        except ValueError as exc:              # the validator passed it; keep the node alive regardless
            self._reject("world_info", Rejection("bad_thresholds", str(exc)))
            return []
        self.info = info
        self.rules = replace(self.rules, run_id=info.run_id)
        th = None if info.thresholds is None else info.thresholds.round(4).tolist()
        self.logs.append(LogLine("info", f"{dual.formulation} coverage, T={dual.period}, run id {info.run_id}, "
                                         f"thresholds={th}"))
        if self.resume_from is None:
            self.feed = DualFeed(dual)
            first = [self.feed.current(0)]
        else:
            r = self.resume_from
            dual.resume(np.asarray(r["lambda"], np.float64), int(r["update_index"]),
                        np.asarray(r["slack"], np.float64))
            self.feed = DualFeed(dual, last_step=int(r["valid_from_step"]))
            first = [self.feed.current(self.feed.last_step)]
            self.logs.append(LogLine("warning", f"restarted: resuming from update {r['update_index']} (valid from step "
                                         f"{self.feed.last_step}), lambda={np.round(dual.lam, 4).tolist()}"))
        held, self.unbound = self.unbound, []
        return self._published(first + [u for m in held for u in self.on_costs(m)])

    def on_costs(self, msg) -> list[Update]:
        if self.feed is None:                # costs may arrive before WorldInfo: checked once bound
            if len(self.unbound) <= self.cfg.episode.num_steps:
                self.unbound.append(msg)
            else:
                self._reject("costs", Rejection("unbound_run", "costs before any valid WorldInfo"))
            return []
        costs = check_costs(msg, self.rules)
        if isinstance(costs, Rejection):
            self._reject("costs", costs)
            return []
        status, updates = self.feed.offer(costs.step, costs.costs)
        if status == CONFLICT:
            self._reject("costs", Rejection("conflicting_costs", f"step {costs.step}: costs differ from the "
                                            f"first valid message for that step; the first one holds"))
        return self._published(updates)

    def _published(self, updates: list[Update]) -> list[Update]:
        if updates:
            self.last_update = updates[-1]
        return updates

    def state(self, u: Update) -> dict:
        """The state file's content for update ``u`` (what a restart resumes from)."""
        return {"update_index": u.index, "valid_from_step": u.valid_from_step, "lambda": u.lam.tolist(),
                "slack": u.slack.tolist(), "formulation": self.cfg.dual.formulation, "run_id": self.run_id}

    def summary(self) -> dict:
        u = self.last_update
        return {"run_id": self.run_id, "bad_input": self.rejections.as_dict(),
                "last_step": None if self.feed is None else self.feed.last_step,
                "last_update": None if u is None else {"index": u.index, "valid_from_step": u.valid_from_step,
                                                       "lambda": u.lam.tolist()}}


def parse_state(text: str) -> dict:
    """A state file's content; ValueError when it cannot be resumed from."""
    import json
    try:
        state = json.loads(text)
        int(state["update_index"]), int(state["valid_from_step"]), list(state["lambda"]), list(state["slack"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"unreadable dual state: {exc}") from exc
    return state
