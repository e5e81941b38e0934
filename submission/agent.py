"""SASAgent: the grid2op agent of SAS (paper section 4.1, Algorithm "search with the action set").

``act()`` reads as the algorithm: is the grid safe? → candidate sources (reconnections and reverts from the safety
rules, the policy's top-K of the action table, generation shifts on top of the best topology when it leaves the
grid above the threshold, unitary topologies near the overloaded lines when the grid is lost) → with the screen
(config ``"screen"``, lightsim2grid): one batched power flow ranks them and ``obs.simulate`` confirms the best
``"confirm"`` (``submission/screened.py``, mixed into the agent); without it, each is simulated (the paper's
search, here) → the minimum risk if it beats do-nothing → fallback. Every simulation of a step draws on one
budget (``max_simulate_per_step``, ``max_ms_per_step`` and the environment's own simulate limits).

It never raises during an episode, and never fails silently either: an exception inside ``act()`` is logged with
its traceback (the first of each episode in full), counted in ``n_exceptions``, and the step falls back to the
best candidate confirmed so far (or do-nothing), counted in ``n_fallbacks``. ``step_records`` keeps one record per
step (what was played, why, at what cost) for the episode logs.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
import traceback
from typing import Any

import numpy as np
from grid2op.Agent import BaseAgent

from . import redispatch, rules
from .actions import ActionTable
from .policy import MLPPolicy, TableOrderPolicy, top_k
from .screened import ScreenedSearch
from .search import Budget, Evaluator, SearchResult, search

logger = logging.getLogger(__name__)

KINDS = ("do-nothing", "table", "unitary", "reconnect", "revert", "redispatch", "fallback")


def action_kind(label: str) -> str:
    """The kind of a chosen action, from its label (see ``KINDS``)."""
    if label.startswith("fallback"):
        return "fallback"
    if "shift:" in label or label.startswith("unwind"):
        return "redispatch"
    head = label.split(":", 1)[0]
    return head if head in KINDS else "do-nothing"


class SASAgent(ScreenedSearch, BaseAgent):
    """Search with the action set, wrapped in the safety rules.

    Args:
        action_space: the environment's action space.
        table: the action table the policy scores.
        policy: a :class:`TableOrderPolicy` or :class:`MLPPolicy` over ``table``.
        config: a validated config (``config.validate_config``: every key present, defaults filled in).
        simulate_limits: the environment's ``(MAX_SIMULATE_PER_STEP, MAX_SIMULATE_PER_EPISODE)``; negative or
            None means no limit.
        screen: a :class:`submission.screen.Screen` over ``table`` when config ``"screen"`` is on and
            lightsim2grid is usable; None: every candidate is simulated (the paper's search).
    """

    def __init__(
        self,
        action_space: Any,
        table: ActionTable,
        policy: TableOrderPolicy | MLPPolicy,
        config: dict,
        simulate_limits: tuple[int | None, int | None] = (None, None),
        screen: Any = None,
    ) -> None:
        super().__init__(action_space)
        self.table, self.policy = table, policy
        self.k = len(table) if config["k"] is None else int(config["k"])
        self.rho_threshold = float(config["rho_threshold"])
        self.revert_rho = float(config["revert_rho"])
        self.maintenance_horizon = int(config["maintenance_horizon"])
        self.widen_when_lost = bool(config["widen_when_lost"])
        self.redispatch = bool(config["redispatch"])
        self.screen, self.n_confirm = screen, int(config["confirm"])
        self.shift_confirm = None if config["shift_confirm"] is None else int(config["shift_confirm"])
        self.widen_rho = None if config["widen_rho"] is None else float(config["widen_rho"])
        self.loss_margin = float(config["loss_margin"])
        margin, gain = config["revert_loss_margin"], config["loss_topology_gain"]
        self.revert_loss_margin = None if margin is None else float(margin)
        self.loss_topology_gain = None if gain is None else float(gain)
        cap = int(config["lost_unitary_cap"])
        self.unitary = rules.UnitaryTopologies(action_space, cap) if cap and screen is not None else None
        per_step, self.per_episode = (None if x is None or x < 0 else int(x) for x in simulate_limits)
        caps = [c for c in (config["max_simulate_per_step"], per_step) if c is not None]
        self.evaluate = Evaluator(Budget(min(caps) if caps else None, float(config["max_ms_per_step"])))
        self.do_nothing = action_space({})
        self.rng = np.random.default_rng(0)
        self.reset(None)

    # -- BaseAgent contract -------------------------------------------------------------------------------------
    def reset(self, obs: Any) -> None:
        """Start of an episode: clear the per-episode counters and records."""
        self.n_steps = self.n_searches = self.n_fallbacks = self.n_screened = self.step_screened = 0
        self._next_dispatch = None
        self.n_act_exceptions = 0
        self.act_traceback: str | None = None
        ev = self.evaluate
        ev.n_simulate, ev.n_errors, ev.first_error = 0, 0, None
        ev.budget.calls_left_in_episode = self.per_episode
        self.act_seconds: list[float] = []
        self.step_records: list[dict] = []
        self.last_label = "do-nothing"

    def seed(self, seed: int) -> tuple:
        """The agent is deterministic; the generator is kept for the BaseAgent contract."""
        self.rng = np.random.default_rng(seed)
        return (seed,)

    def act(self, observation: Any, reward: float, done: bool = False) -> Any:
        start = time.perf_counter()
        calls_before, self.step_screened = self.evaluate.n_simulate, 0
        self.evaluate.start_step()
        try:
            action, label, after = self._decide(observation)
        except Exception:  # act() must never raise during an episode, nor fail in silence
            self._record_exception()
            action, label, after = self._fallback()
        self.last_label = label
        seconds = time.perf_counter() - start
        self.act_seconds.append(seconds)
        self.step_records.append(self._record(observation, label, after, calls_before, seconds))
        self.n_steps += 1
        return action

    # -- the algorithm ------------------------------------------------------------------------------------------
    def _decide(self, obs: Any) -> tuple[Any, str, float | None]:
        """(action, label, its predicted risk) for one observation."""
        if self.screen is not None:
            return self._decide_screened(obs)
        asp = self.action_space
        self.evaluate.stress = rules.maintenance_stress(obs, asp, self.maintenance_horizon)
        dn_risk = self.evaluate(obs, self.do_nothing, "do-nothing")
        reconnect = rules.reconnections(obs, asp, self.maintenance_horizon)
        if not rules.needs_action(obs, dn_risk, self.rho_threshold):
            found = self._safe_step(obs, reconnect)
        else:
            found = self._act_on_risk(obs, reconnect, dn_risk)
        return (found.action, found.label, found.risk) if found else (self.do_nothing, "do-nothing", dn_risk)

    def _safe_step(self, obs: Any, reconnect: list) -> SearchResult | None:
        """The grid is safe: reconnect a line, else (loadings low) revert a substation or unwind redispatch."""
        found = search(obs, reconnect, self.evaluate, baseline_risk=self.rho_threshold)
        if found is None and float(np.nanmax(obs.rho)) < self.revert_rho:
            found = search(obs, rules.reverts(obs, self.action_space), self.evaluate, baseline_risk=self.revert_rho)
            if found is None and self.redispatch:
                unwind = redispatch.unwind(obs, self.action_space)
                found = search(obs, unwind, self.evaluate, baseline_risk=self.revert_rho)
        return found

    def _act_on_risk(self, obs: Any, reconnect: list, dn_risk: float | None) -> SearchResult | None:
        """The grid needs action: reconnections and the action set, widened when lost, then redispatch."""
        asp = self.action_space
        self.n_searches += 1
        ranking = top_k(self.policy.scores(obs), len(self.table))
        candidates = itertools.chain(reconnect, rules.table_candidates(obs, self.table, ranking[: self.k], asp))
        found = search(obs, candidates, self.evaluate, dn_risk)
        lost = self.widen_when_lost and dn_risk is None
        if lost and (found is None or found.risk >= 1.0) and self.k < len(ranking) and not self.evaluate.exhausted:
            # the action set did not clear the overload and doing nothing ends the game: the rest of the table
            baseline = found.risk if found else dn_risk
            rest = rules.table_candidates(obs, self.table, ranking[self.k :], asp)
            found = search(obs, rest, self.evaluate, baseline) or found
        if self.redispatch and (found is None or found.risk >= self.rho_threshold) and not self.evaluate.exhausted:
            base = found or SearchResult(self.do_nothing, "do-nothing", math.inf if dn_risk is None else dn_risk, 0)
            found = redispatch.shift_generation(obs, asp, base, self.evaluate)
        return found

    # -- fallbacks and records ----------------------------------------------------------------------------------
    def _record_exception(self) -> None:
        self.n_act_exceptions += 1
        if self.act_traceback is None:
            self.act_traceback = traceback.format_exc()
            logger.error("SASAgent.act raised (first time this episode); falling back:\n%s", self.act_traceback)
        else:
            logger.error("SASAgent.act raised again (%d this episode); falling back", self.n_act_exceptions)

    def _fallback(self) -> tuple[Any, str, float | None]:
        self.n_fallbacks += 1
        ev = self.evaluate
        if ev.best_action is not None and math.isfinite(ev.best_risk):
            return ev.best_action, "fallback:best-so-far", ev.best_risk
        return self.do_nothing, "fallback:do-nothing", None

    def _record(self, obs: Any, label: str, after: float | None, calls_before: int, seconds: float) -> dict:
        try:
            before = float(np.max(np.asarray(obs.rho, dtype=np.float64)))
        except Exception:
            before = math.nan
        return {
            "step": self.n_steps,
            "label": label,
            "kind": action_kind(label),
            "n_simulate": self.evaluate.n_simulate - calls_before,
            "n_screened": self.step_screened,
            "risk_before": before,
            "risk_after": None if after is None or not math.isfinite(after) else float(after),
            "act_ms": seconds * 1000.0,
            "budget_spent": bool(self.evaluate.exhausted),
        }

    # -- per-episode counters -----------------------------------------------------------------------------------
    @property
    def n_simulate(self) -> int:
        """simulate calls made by this agent in the current episode."""
        return self.evaluate.n_simulate

    @property
    def n_exceptions(self) -> int:
        """Exceptions caught this episode: inside act() itself, and obs.simulate calls that raised."""
        return self.n_act_exceptions + self.evaluate.n_errors

    @property
    def first_traceback(self) -> str | None:
        return self.act_traceback or self.evaluate.first_error
