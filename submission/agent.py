"""SASAgent: the grid2op agent of SAS (paper section 4.1, Algorithm "search with the action set").

``act()`` reads as the algorithm: is the grid safe? → safety rules (reconnect, revert) → the policy's top-K of
the action table → simulate-and-pick search → do-nothing fallback. It never raises during an episode: anything
unexpected is logged and the best safe candidate found so far (or do-nothing) is returned.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from typing import Any

import numpy as np
from grid2op.Agent import BaseAgent

from . import rules
from .actions import ActionTable
from .policy import MLPPolicy, TableOrderPolicy, top_k
from .search import Evaluator, search

logger = logging.getLogger(__name__)

DEFAULTS = {
    "k": None,  # None: the whole table (K = N)
    "rho_threshold": 0.95,
    "revert_rho": 0.8,
    "early_stop_risk": None,
    "maintenance_horizon": 12,
    "emergency_full_table": False,  # still overloaded after the top-K: search the rest of the table too
}


class SASAgent(BaseAgent):
    """Search with the action set, wrapped in the safety rules.

    Args:
        action_space: the environment's action space.
        table: the action table the policy scores.
        policy: a :class:`TableOrderPolicy` or :class:`MLPPolicy` over ``table``.
        config: thresholds and K (see ``DEFAULTS``; unknown keys are ignored here).
    """

    def __init__(
        self, action_space: Any, table: ActionTable, policy: TableOrderPolicy | MLPPolicy, config: dict
    ) -> None:
        super().__init__(action_space)
        self.table, self.policy = table, policy
        cfg = {**DEFAULTS, **{k: config[k] for k in DEFAULTS if k in config}}
        self.k = len(table) if cfg["k"] is None else int(cfg["k"])
        self.rho_threshold = float(cfg["rho_threshold"])
        self.revert_rho = float(cfg["revert_rho"])
        self.early_stop_risk = None if cfg["early_stop_risk"] is None else float(cfg["early_stop_risk"])
        self.maintenance_horizon = int(cfg["maintenance_horizon"])
        self.emergency_full_table = bool(cfg["emergency_full_table"])
        if self.k < 0:
            raise ValueError(f"config 'k' must be >= 0, got {self.k}")
        self.evaluate = Evaluator()
        self.do_nothing = action_space({})
        self.rng = np.random.default_rng(0)
        self.reset(None)

    # -- BaseAgent contract -------------------------------------------------------------------------------------
    def reset(self, obs: Any) -> None:
        """Start of an episode: clear the per-episode counters."""
        self.n_steps = 0
        self.n_searches = 0
        self.evaluate.n_simulate = 0
        self.act_seconds: list[float] = []
        self.last_label = "do-nothing"

    def seed(self, seed: int) -> tuple:
        """The agent is deterministic; the generator is kept for the BaseAgent contract."""
        self.rng = np.random.default_rng(seed)
        return (seed,)

    def act(self, observation: Any, reward: float, done: bool = False) -> Any:
        start = time.perf_counter()
        self.evaluate.start_step()
        try:
            action, self.last_label = self._decide(observation)
        except Exception:  # act() must never raise during an episode
            logger.exception("SASAgent.act failed; falling back to the best safe candidate so far")
            action, self.last_label = self._fallback()
        self.n_steps += 1
        self.act_seconds.append(time.perf_counter() - start)
        return action

    # -- the algorithm ------------------------------------------------------------------------------------------
    def _decide(self, obs: Any) -> tuple[Any, str]:
        asp = self.action_space
        self.evaluate.start_step(rules.maintenance_stress(obs, asp, self.maintenance_horizon))
        dn_risk = self.evaluate(obs, self.do_nothing)
        reconnect = rules.reconnections(obs, asp, self.maintenance_horizon)

        if not rules.needs_action(obs, dn_risk, self.rho_threshold):
            found = search(obs, reconnect, self.evaluate, baseline_risk=self.rho_threshold)
            if found is None and float(obs.rho.max()) < self.revert_rho:
                found = search(obs, rules.reverts(obs, asp), self.evaluate, baseline_risk=self.revert_rho)
            return (found.action, found.label) if found else (self.do_nothing, "do-nothing")

        self.n_searches += 1
        ranking = top_k(self.policy.scores(obs), len(self.table))
        candidates = itertools.chain(reconnect, rules.table_candidates(obs, self.table, ranking[: self.k], asp))
        found = search(obs, candidates, self.evaluate, dn_risk, self.early_stop_risk)
        if self.emergency_full_table and (found is None or found.risk >= 1.0) and self.k < len(ranking):
            # the action set did not clear the overload: widen to the rest of the table (the paper's K = N)
            baseline = found.risk if found else dn_risk
            rest = rules.table_candidates(obs, self.table, ranking[self.k :], asp)
            found = search(obs, rest, self.evaluate, baseline, self.early_stop_risk) or found
        return (found.action, found.label) if found else (self.do_nothing, "do-nothing")

    def _fallback(self) -> tuple[Any, str]:
        ev = self.evaluate
        if ev.best_action is not None and math.isfinite(ev.best_risk):
            return ev.best_action, "fallback:best-so-far"
        return self.do_nothing, "fallback:do-nothing"

    @property
    def n_simulate(self) -> int:
        """simulate calls made by this agent in the current episode."""
        return self.evaluate.n_simulate
