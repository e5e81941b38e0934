"""The confirming half of SAS's search (paper section 4.1): ``obs.simulate`` judges candidates, ``confirm`` picks.

A candidate is dropped when its simulation raises, reports an illegal or ambiguous action or an exception, ends
the game, or yields a non-finite loading. Its risk (``submission/risk.py``) is the simulated max rho, or its
maintenance risk when worse: the scorer's when it modelled the losses of the lines due for maintenance, else
simulate's stress test (the candidate simulated again with each outage's lines out, the worst counting).
:func:`confirm` is the agent's only picker: the best-scored candidates and the rows the scorer could not model are
simulated, and the winner among those that beat the baseline is returned.

Every simulation of a step goes through one :class:`Evaluator`, which holds the step's :class:`Budget` (simulate
calls and wall-clock time): once it is spent, nothing more is simulated and the best confirmed so far stands.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import risk
from .scorer import Candidate, Scored

logger = logging.getLogger(__name__)

#: a scored candidate whose risk is this much above the baseline it must beat is not simulated: the screen
#: reproduces simulate's max rho to ~1e-6 on the rows it models (benchmarks/screen.py), so it could not win
SCREEN_SKIP_MARGIN = 0.05


def rejected(info: dict) -> bool:
    """The simulation refused or failed the action: illegal, ambiguous, or an exception inside grid2op."""
    return bool(info.get("is_illegal") or info.get("is_ambiguous") or info.get("exception"))


@dataclass
class Budget:
    """What one act() may spend: work (simulate calls, screened rows) and milliseconds (None: no limit of that kind).

    The work limits make a step's decisions a function of the observation alone, whatever the machine's speed;
    the time limit is the outer safety net. ``calls_left_in_episode`` mirrors grid2op's
    ``MAX_SIMULATE_PER_EPISODE`` when the environment sets it.
    """

    max_calls: int | None = None
    max_ms: float | None = None
    calls_left_in_episode: int | None = None
    max_rows: int | None = None
    calls: int = 0
    rows: int = 0
    started: float = field(default_factory=time.perf_counter)

    def start_step(self) -> None:
        self.calls, self.rows, self.started = 0, 0, time.perf_counter()

    def rows_left(self) -> bool:
        """True while the screen may power-flow another batch this step."""
        return self.max_rows is None or self.rows < self.max_rows

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self.started) * 1000.0

    def left(self, overtime: bool = False) -> bool:
        """True while another simulate call fits in the step's (and the episode's) budget; ``overtime`` ignores
        the time limit (never the call limits, which the environment may enforce)."""
        if self.max_calls is not None and self.calls >= self.max_calls:
            return False
        if self.calls_left_in_episode is not None and self.calls_left_in_episode <= 0:
            return False
        return overtime or self.max_ms is None or self.elapsed_ms() < self.max_ms

    def spend(self) -> None:
        self.calls += 1
        if self.calls_left_in_episode is not None:
            self.calls_left_in_episode -= 1


@dataclass
class Evaluator:
    """Simulates candidates within the budget, counts calls and errors, runs the maintenance stress test.

    ``stress`` (set each step by :meth:`start_step`; :func:`~submission.rules.maintenance_stress`) holds, per
    outage planned maintenance brings, the disconnections that play it; a candidate whose maintenance risk the
    scorer did not model is simulated again combined with each outage (the worst counts, as the screen's outages
    do; a combination that is not a legal action, e.g. the candidate itself changes a line status, is left out,
    and when all are, only the plain simulation counts).
    A simulation that raises drops the candidate and is counted in ``n_errors`` (the first traceback is kept in
    ``first_error``): it is never normal.
    """

    budget: Budget = field(default_factory=Budget)
    stress: Any = None
    n_simulate: int = 0
    n_errors: int = 0
    first_error: str | None = None
    exhausted: bool = False
    best_risk: float = math.inf
    best_action: Any = None
    last_obs: Any = None
    overtime_left: bool = True

    def start_step(self, stress: Any = None) -> None:
        """Forget the previous step's best candidate, restart the step's budget, set this step's stress test."""
        self.stress, self.best_risk, self.best_action, self.exhausted = stress, math.inf, None, False
        self.last_obs, self.overtime_left = None, True
        self.budget.start_step()

    def __call__(self, obs: Any, action: Any, maintenance: float = math.nan, overtime: bool = False) -> float | None:
        """The candidate's risk, or None when it is dropped or the budget is spent (then ``exhausted`` is set).

        ``maintenance``: its maintenance risk as the scorer modelled it (NaN: the stress test tells it).
        ``overtime``: if the step's time is spent, still simulate this one candidate (once per step): a screen
        that took the whole budget must not leave the step with nothing confirmed."""
        if overtime and self.overtime_left and not self.budget.left() and self.budget.left(overtime=True):
            self.overtime_left, self.exhausted = False, False
            value = self._evaluate(obs, action, maintenance, overtime=True)
            self.exhausted = True
        else:
            value = self._evaluate(obs, action, maintenance)
        if value is not None and value < self.best_risk:
            self.best_risk, self.best_action = value, action
        return value

    def simulate(self, obs: Any, action: Any, overtime: bool = False) -> tuple[Any, bool, dict] | None:
        """One counted ``obs.simulate``; None when the budget is spent or the simulation raised."""
        if not self.budget.left(overtime):
            self.exhausted = True
            return None
        self.budget.spend()
        self.n_simulate += 1
        try:
            sim_obs, _, done, info = obs.simulate(action)
        except Exception:  # a raising backend is a dropped candidate, never a crash; but it is counted
            self.n_errors += 1
            if self.first_error is None:
                self.first_error = traceback.format_exc()
                logger.error("obs.simulate raised (first time this episode):\n%s", self.first_error)
            return None
        return sim_obs, bool(done), info

    def _evaluate(self, obs: Any, action: Any, maintenance: float, overtime: bool = False) -> float | None:
        result = self.simulate(obs, action, overtime)
        self.last_obs = None if result is None else result[0]
        if result is None or result[1] or rejected(result[2]):
            return None
        own = risk.max_rho(result[0].rho)
        if not math.isfinite(own):
            return None
        if math.isnan(maintenance) and self.stress is not None:
            maintenance = self.stress_test(obs, action)
        return risk.combined(own, maintenance)

    def stress_test(self, obs: Any, action: Any) -> float:
        """The maintenance risk by simulation: the worst of ``action`` under each outage of the stress test, over
        those simulated before the budget ran out (NaN when it cannot be told: no line due, no combination a legal
        action, or no budget). An outage of several lines is simulated in one action; where the rules refuse that,
        each of its lines alone counts instead."""
        found = math.nan
        for ways in self.stress or ():
            for way in ways:
                value = self._stressed(obs, action, way)
                if value is None:
                    return found  # the budget is spent
                found = float(np.fmax(found, value))
                if len(ways) > 1 and way is ways[0] and not math.isnan(value):
                    break  # the whole outage in one action was legal: its lines alone are not needed
        return found

    def _stressed(self, obs: Any, action: Any, stress: Any) -> float | None:
        """``action`` combined with one stress, simulated: its maintenance risk, NaN when the combination is not a
        legal action, None when the budget is spent."""
        try:
            combined = action + stress
        except Exception:
            return math.nan
        stressed = self.simulate(obs, combined)
        if stressed is None:
            return None
        return math.nan if rejected(stressed[2]) else risk.stressed(stressed[1], stressed[0].rho)


@dataclass
class SearchResult:
    """The chosen candidate and its risk (max rho, maintenance losses included)."""

    action: Any
    label: str
    risk: float
    n_candidates: int


@dataclass
class Confirmed:
    """What :func:`confirm` found: the winner (None: nothing beat the baseline), every candidate's confirmed risk
    (inf where it was not simulated or was dropped), and what the scorer said of them."""

    best: SearchResult | None
    risks: np.ndarray
    scored: Scored


def simulated_risk(obs: Any, action: Any) -> float | None:
    """Risk after ``action`` by one unbudgeted ``obs.simulate``, or None when the candidate is dropped."""
    return Evaluator()(obs, action)


def confirm(
    obs: Any,
    candidates: list[Candidate],
    scored: Scored,
    evaluate: Evaluator,
    baseline: float | None,
    n_confirm: int,
    first_k: int,
    loss_margin: float = 0.0,
) -> Confirmed:
    """Simulate the ``n_confirm`` best-scored candidates (except those the scorer shows losing to ``baseline`` by
    :data:`SCREEN_SKIP_MARGIN` or more), then the rows the scorer could not model among the first ``first_k``, in
    order; the winner is :func:`submission.risk.pick`'s among those that beat ``baseline`` (None: do-nothing ends
    the game, any valid candidate may win), the scored losses breaking near-ties within ``loss_margin``."""
    value = scored.risk
    modelled = np.flatnonzero(np.isfinite(value))
    order = modelled[np.argsort(value[modelled], kind="stable")][: max(0, n_confirm)]
    if baseline is not None:  # what the scorer already shows losing to the baseline is not simulated
        order = order[value[order] < baseline + SCREEN_SKIP_MARGIN]
    unmodelled = [i for i in range(min(first_k, len(candidates))) if np.isnan(value[i])]
    confirmed = np.full(len(candidates), math.inf)
    tried: list[int] = []
    for i in [*order, *unmodelled]:
        found = evaluate(obs, candidates[i].action, float(scored.maint[i]), overtime=not tried)
        if found is not None:
            confirmed[i] = found
            tried.append(int(i))
        if evaluate.exhausted:
            break
    losses = [float(scored.losses[i]) if np.isfinite(scored.losses[i]) else math.nan for i in tried]
    won = risk.pick([float(confirmed[i]) for i in tried], losses, baseline, loss_margin)
    if won is None:
        return Confirmed(None, confirmed, scored)
    i = tried[won]
    best = SearchResult(candidates[i].action, candidates[i].label, float(confirmed[i]), len(candidates))
    return Confirmed(best, confirmed, scored)
