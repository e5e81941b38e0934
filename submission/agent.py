"""SASAgent: the grid2op agent of SAS (paper section 4.1, Algorithm "search with the action set").

``act()`` reads as the algorithm (``submission/pipeline.py`` holds the stages): do-nothing scored → is the grid
safe? → candidate sources (on a quiet step the safety rules' reconnections, reverts and unwinds; when the grid
needs action, reconnections and the policy's top-K of the action table, the rest of the table while that is not
enough, generation shifts on top of the best topology) → the scorer (the screen, config ``"screen"``, or nothing:
every candidate simulated, the paper's search) → ``obs.simulate`` confirms the best (``search.confirm``, the one
picker) → the minimum risk (``submission/risk.py``) if it beats do-nothing → fallback. Every simulation of a step
draws on one budget: work (``max_simulate_per_step``, ``max_rows_per_step``, the environment's own simulate limits)
and, as the outer safety net, time (``max_ms_per_step``).

It never raises during an episode, and never fails silently either: an exception inside ``act()`` is logged with
its traceback (the first of each episode in full), counted in ``n_exceptions``, and the step falls back to the
best candidate confirmed so far (or do-nothing), counted in ``n_fallbacks``. ``step_records`` keeps one record per
step (what was played, why, at what cost) for the episode logs.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from typing import Any

import numpy as np
from grid2op.Agent import BaseAgent

from .actions import ActionTable
from .pipeline import Pipeline, Settings
from .policy import MLPPolicy, TableOrderPolicy
from .scorer import NullScorer, ScreenScorer
from .search import Budget, Evaluator
from .threat import Opponent, Watch

logger = logging.getLogger(__name__)

KINDS = ("do-nothing", "table", "reconnect", "revert", "redispatch", "guard", "fallback")


def action_kind(label: str) -> str:
    """The kind of a chosen action, from its label (see ``KINDS``)."""
    if label.startswith("fallback"):
        return "fallback"
    if label.startswith("guard"):
        return "guard"
    if "shift:" in label or label.startswith("unwind"):
        return "redispatch"
    head = label.split(":", 1)[0]
    return head if head in KINDS else "do-nothing"


class SASAgent(BaseAgent):
    """Search with the action set, wrapped in the safety rules.

    Args:
        action_space: the environment's action space.
        table: the action table the policy scores.
        policy: a :class:`TableOrderPolicy` or :class:`MLPPolicy` over ``table``.
        config: a validated config (``config.validate_config``: every key present, defaults filled in).
        simulate_limits: the environment's ``(MAX_SIMULATE_PER_STEP, MAX_SIMULATE_PER_EPISODE)``; negative or
            None means no limit.
        screen: a :class:`submission.screen.Screen` over ``table`` when config ``"screen"`` is on and
            lightsim2grid is usable; None: the scorer models nothing and every candidate is simulated.
        opponent: the environment's opponent (``Opponent.from_env``), which the guard (config ``guard_limit``)
            prepares for; None: no guard.
    """

    def __init__(
        self,
        action_space: Any,
        table: ActionTable,
        policy: TableOrderPolicy | MLPPolicy,
        config: dict,
        simulate_limits: tuple[int | None, int | None] = (None, None),
        screen: Any = None,
        opponent: Opponent | None = None,
    ) -> None:
        super().__init__(action_space)
        self.table, self.screen = table, screen
        self.settings = Settings.from_config(config, len(table))
        per_step, self.per_episode = (None if x is None or x < 0 else int(x) for x in simulate_limits)
        caps = [c for c in (config["max_simulate_per_step"], per_step) if c is not None]
        ms, rows = float(config["max_ms_per_step"]), config["max_rows_per_step"]
        self.evaluate = Evaluator(Budget(min(caps) if caps else None, ms, max_rows=rows))
        scorer = NullScorer() if screen is None else ScreenScorer(screen)
        self.watch = None if opponent is None else Watch(opponent)
        self.pipeline = Pipeline(action_space, table, policy, self.settings, scorer, self.evaluate, self.watch)
        self.do_nothing = action_space({})
        self.rng = np.random.default_rng(0)
        self.reset(None)

    @property
    def policy(self) -> TableOrderPolicy | MLPPolicy:
        """The policy that ranks the table (the pipeline's: ES rollouts replace it with θ's)."""
        return self.pipeline.policy

    @policy.setter
    def policy(self, policy: TableOrderPolicy | MLPPolicy) -> None:
        self.pipeline.policy = policy

    # -- BaseAgent contract -------------------------------------------------------------------------------------
    def reset(self, obs: Any) -> None:
        """Start of an episode: clear the per-episode counters and records, and the screen's memory."""
        self.n_steps = self.n_searches = self.n_fallbacks = 0
        self.pipeline.reset()
        if self.watch is not None:
            self.watch.reset()
        self.n_act_exceptions = 0
        self.act_traceback: str | None = None
        ev = self.evaluate
        ev.n_simulate, ev.n_errors, ev.first_error = 0, 0, None
        ev.budget.calls_left_in_episode = self.per_episode
        self.act_seconds: list[float] = []
        self.step_records: list[dict] = []
        self.last_label = "do-nothing"
        if self.screen is not None:
            self.screen.reset()  # an episode's decisions depend on it alone, not on the episodes played before

    def seed(self, seed: int) -> tuple:
        """The agent is deterministic; the generator is kept for the BaseAgent contract."""
        self.rng = np.random.default_rng(seed)
        return (seed,)

    def act(self, observation: Any, reward: float, done: bool = False) -> Any:
        start = time.perf_counter()
        calls_before = self.evaluate.n_simulate
        self.pipeline.step_screened = 0  # this step's, even if act() raises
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
        step = self.pipeline.begin(obs)  # do-nothing scored; quiet unless a line is, or would be, loaded
        if step.quiet:
            found = self.pipeline.quiet_step(step)  # reconnect, revert, unwind, lower the losses
        else:
            self.n_searches += 1
            found = self.pipeline.risk_step(step)  # the action set, the rest of the table, generation shifts
        if found:
            return found.action, found.label, found.risk
        return self.do_nothing, "do-nothing", step.do_nothing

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
            "n_screened": self.pipeline.step_screened,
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
    def n_screened(self) -> int:
        """candidate rows power-flowed by the screen in the current episode."""
        return self.pipeline.n_screened

    @property
    def n_exceptions(self) -> int:
        """Exceptions caught this episode: inside act() itself, and obs.simulate calls that raised."""
        return self.n_act_exceptions + self.evaluate.n_errors

    @property
    def first_traceback(self) -> str | None:
        return self.act_traceback or self.evaluate.first_error
