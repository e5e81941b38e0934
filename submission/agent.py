"""SASAgent: the grid2op agent of SAS (paper section 4.1, Algorithm "search with the action set").

``act()`` reads as the algorithm: is the grid safe? → safety rules (reconnect, revert) → the policy's top-K of
the action table → simulate-and-pick search → optionally, generation shifts on top of the best topology when it
leaves the grid above the threshold (config ``"redispatch"``) → do-nothing fallback. It never raises during an
episode: anything unexpected is logged and the best safe candidate found so far (or do-nothing) is returned.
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
from .search import Evaluator, RiskModel, SearchResult, search, simulated_risk

logger = logging.getLogger(__name__)

DEFAULTS = {
    "k": None,  # None: the whole table (K = N)
    "rho_threshold": 0.95,
    "revert_rho": 0.8,
    "early_stop_risk": None,
    "maintenance_horizon": 12,
    "emergency_full_table": False,  # still overloaded after the top-K: search the rest of the table too
    "widen_when_lost": False,  # the same, but only when do-nothing is simulated to end the game
    "overflow_weight": 0.0,  # > 0: an overloaded line weighs more as its overflow counter nears the limit
    "overflow_allowed": 2,  # the environment's NB_TIMESTEP_OVERFLOW_ALLOWED (grid2op's default is 2)
    "attack_lines": [],  # names of the lines an opponent may attack
    "fragility_penalty": 0.1,  # risk added per attack line whose loss alone would split the grid
    "redispatch": False,  # the best topology leaves risk >= rho_threshold: try shifting generation on top of it
    "n1_limit": None,  # a number: shift generation ahead of time while losing one attack line would exceed it
    "n1_budget": 60.0,  # MW: preventive shifts stop once the summed |target dispatch| reaches this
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
        self.widen_when_lost = bool(cfg["widen_when_lost"])
        self.redispatch = bool(cfg["redispatch"])
        if self.k < 0:
            raise ValueError(f"config 'k' must be >= 0, got {self.k}")
        lines = [str(n) for n in cfg["attack_lines"]]
        islanding = rules.Islanding(action_space, lines) if lines else None  # also checks the names
        self.islanding = islanding if float(cfg["fragility_penalty"]) else None
        self.n1_limit = None if cfg["n1_limit"] is None else float(cfg["n1_limit"])
        self.n1_budget = float(cfg["n1_budget"])
        self.attack_ids = [int(line) for line in islanding.lines] if islanding else []
        if self.n1_limit is not None and not self.attack_ids:
            raise ValueError("config 'n1_limit' needs 'attack_lines' (the lines whose loss to anticipate)")
        score = RiskModel(
            float(cfg["overflow_weight"]), int(cfg["overflow_allowed"]), self.islanding, float(cfg["fragility_penalty"])
        )
        if score.overflow_allowed < 1:
            raise ValueError(f"config 'overflow_allowed' must be >= 1, got {score.overflow_allowed}")
        self.evaluate = Evaluator(score=score)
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
            fragile = found is None and self.islanding is not None and self.islanding.count(obs) > 0
            if found is None and (fragile or float(obs.rho.max()) < self.revert_rho):
                # back towards the reference topology when loadings are low, or when an attack could split the grid
                baseline = dn_risk if fragile else self.revert_rho
                found = search(obs, rules.reverts(obs, asp), self.evaluate, baseline_risk=baseline)
            worst = self._worst_contingency(obs) if found is None and self.n1_limit is not None else None
            if worst is not None and worst[0] > self.n1_limit:
                found = self._preventive_shift(obs, worst)
            elif found is None and self.redispatch and float(obs.rho.max()) < self.revert_rho:
                unwind = rules.redispatch_unwind(obs, asp)
                if worst is not None:  # unwinding must not bring back what the preventive shifts removed
                    unwind = [(lb, a) for lb, a in unwind if self._contingency_risk(obs, a, worst[1]) < self.n1_limit]
                found = search(obs, unwind, self.evaluate, baseline_risk=self.revert_rho)
            return (found.action, found.label) if found else (self.do_nothing, "do-nothing")

        self.n_searches += 1
        ranking = top_k(self.policy.scores(obs), len(self.table))
        candidates = itertools.chain(reconnect, rules.table_candidates(obs, self.table, ranking[: self.k], asp))
        found = search(obs, candidates, self.evaluate, dn_risk, self.early_stop_risk)
        widen = self.emergency_full_table or (self.widen_when_lost and dn_risk is None)
        if widen and (found is None or found.risk >= 1.0) and self.k < len(ranking):
            # the action set did not clear the overload: widen to the rest of the table (the paper's K = N)
            baseline = found.risk if found else dn_risk
            rest = rules.table_candidates(obs, self.table, ranking[self.k :], asp)
            found = search(obs, rest, self.evaluate, baseline, self.early_stop_risk) or found
        if self.redispatch and (found is None or found.risk >= self.rho_threshold):
            lost = math.inf if dn_risk is None else dn_risk
            found = self._shift_generation(obs, found or SearchResult(self.do_nothing, "do-nothing", lost, 0))
        return (found.action, found.label) if found else (self.do_nothing, "do-nothing")

    # -- anticipating the loss of an attack line (N-1 on the attackable lines) ---------------------------------
    def _contingency_risk(self, obs: Any, action: Any, line: int) -> float:
        """Risk after ``action`` with ``line`` lost too; infinite when that ends the game or is not simulable."""
        self.evaluate.n_simulate += 1
        cut = self.action_space({"set_line_status": [(line, -1)]})
        value = simulated_risk(obs, action + cut)
        return math.inf if value is None else value

    def _worst_contingency(self, obs: Any) -> tuple[float, int] | None:
        """(risk, line) of the worst connected attack line whose loss the grid survives, or None."""
        status = np.asarray(obs.line_status)
        found = []
        for line in self.attack_ids:
            if status[line]:
                value = self._contingency_risk(obs, self.do_nothing, line)
                if math.isfinite(value):  # a loss that splits the grid is not something redispatch fixes
                    found.append((value, line))
        return max(found) if found else None

    def _preventive_shift(self, obs: Any, worst: tuple[float, int]) -> SearchResult | None:
        """One generation shift that lowers the worst contingency's risk, chosen by per-generator sensitivities.

        Each redispatchable generator with room is moved by its ramp (the grid2op compensation spreads the
        difference over the others) and the change in the contingency's risk per MW is its sensitivity; the
        pair (up = most relieving, down = least relieving) is then simulated with and without the contingency,
        and played only if it lowers the contingency's risk and keeps the grid itself below the threshold.
        """
        asp = self.action_space
        risk_now, line = worst
        room = self.n1_budget - float(np.abs(np.asarray(obs.target_dispatch)).sum())
        if room < 0.5:  # keep the rest of the generators' flexibility for corrective shifts
            return None
        up, down = rules.redispatch_room(obs, asp)
        sensitivity = {}
        for g in np.flatnonzero(np.asarray(asp.gen_redispatchable)):
            amount = float(up[g]) if up[g] >= 0.5 else -float(down[g]) if down[g] >= 0.5 else 0.0
            if amount:
                value = self._contingency_risk(obs, asp({"redispatch": [(int(g), amount)]}), int(line))
                if math.isfinite(value):
                    sensitivity[int(g)] = (value - risk_now) / amount
        ups = [g for g in sensitivity if up[g] >= 0.5]
        downs = [g for g in sensitivity if down[g] >= 0.5]
        if not ups or not downs:
            return None
        g_up = min(ups, key=sensitivity.get)
        g_down = max((g for g in downs if g != g_up), key=sensitivity.get, default=None)
        if g_down is None or sensitivity[g_up] >= sensitivity[g_down]:
            return None
        amount = float(min(up[g_up], down[g_down], room / 2))
        shift = asp({"redispatch": [(g_up, amount), (g_down, -amount)]})
        if self._contingency_risk(obs, shift, int(line)) >= risk_now - 1e-3:
            return None
        value = self.evaluate(obs, shift)
        if value is None or value >= self.rho_threshold:
            return None
        return SearchResult(
            shift, f"prevent:{asp.name_line[line]}:{asp.name_gen[g_down]}>{asp.name_gen[g_up]}", value, 1
        )

    def _shift_generation(self, obs: Any, base: SearchResult) -> SearchResult | None:
        """Redispatch on top of ``base``: every single shift between two generators, then the best disjoint ones
        combined (one action may redispatch any number of generators)."""
        scored = []
        for (label, action), pair in rules.redispatch_shifts(obs, self.action_space, base):
            value = self.evaluate(obs, action)
            if value is not None and value < base.risk:
                scored.append((value, label, action, pair))
        if not scored:
            return base if math.isfinite(base.risk) else None
        scored.sort(key=lambda item: item[0])
        best = SearchResult(scored[0][2], scored[0][1], scored[0][0], len(scored))
        used, combined, labels = set(scored[0][3]), scored[0][2], [scored[0][1]]
        for value, label, action, pair in scored[1:]:
            if used & set(pair):
                continue
            used |= set(pair)
            combined = combined + action
            labels.append(label.rsplit("+", 1)[1])
            value = self.evaluate(obs, combined)
            if value is not None and value < best.risk:
                best = SearchResult(combined, "+".join(labels), value, len(scored))
            if len(labels) == 3:
                break
        return best

    def _fallback(self) -> tuple[Any, str]:
        ev = self.evaluate
        if ev.best_action is not None and math.isfinite(ev.best_risk):
            return ev.best_action, "fallback:best-so-far"
        return self.do_nothing, "fallback:do-nothing"

    @property
    def n_simulate(self) -> int:
        """simulate calls made by this agent in the current episode."""
        return self.evaluate.n_simulate
