"""Search with the action set (SAS, paper section 4.1): simulate every candidate, keep the minimum-risk one.

Risk is the highest line loading (max rho) that ``obs.simulate`` predicts for the next step. A candidate is
dropped when the simulation raises, reports an illegal or ambiguous action or an exception, ends the game, or
yields a non-finite risk. The search returns the best candidate only when it beats doing nothing.

Every simulation of a step goes through one :class:`Evaluator`, which holds the step's :class:`Budget`
(simulate calls and wall-clock time): once it is spent, nothing more is simulated and the search plays the best
candidate confirmed so far.
"""

from __future__ import annotations

import logging
import math
import time
import traceback
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: risk given to a candidate whose stress test (the anticipated maintenance) ends the game: worse than any
#: real loading, but still comparable, so that a candidate surviving the stress always wins.
STRESS_FAILURE_RISK = 10.0


def risk(sim_obs: Any) -> float:
    """Max rho over lines of a simulated observation; NaN or empty loads count as infinitely risky."""
    rho = np.asarray(sim_obs.rho, dtype=np.float64)
    if rho.size == 0 or not np.all(np.isfinite(rho)):
        return math.inf
    return float(rho.max())


def rejected(info: dict) -> bool:
    """The simulation refused or failed the action: illegal, ambiguous, or an exception inside grid2op."""
    return bool(info.get("is_illegal") or info.get("is_ambiguous") or info.get("exception"))


@dataclass
class Budget:
    """What one act() may spend: simulate calls and milliseconds (None: no limit of that kind).

    ``calls_left_in_episode`` mirrors grid2op's ``MAX_SIMULATE_PER_EPISODE`` when the environment sets it.
    """

    max_calls: int | None = None
    max_ms: float | None = None
    calls_left_in_episode: int | None = None
    calls: int = 0
    started: float = field(default_factory=time.perf_counter)

    def start_step(self) -> None:
        self.calls, self.started = 0, time.perf_counter()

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
    """Simulates candidates within the budget, counts calls and errors, applies the optional stress test.

    With ``stress`` set, a candidate is also simulated combined with ``stress`` (the disconnection of the lines
    about to go into maintenance); its risk is the worse of the two, so a topology that only holds while those
    lines are in service loses. When the combination is not a legal single action (e.g. the candidate itself
    changes a line status), only the plain simulation counts. A simulation that raises drops the candidate and is
    counted in ``n_errors`` (the first traceback is kept in ``first_error``): it is never normal.
    """

    budget: Budget = field(default_factory=Budget)
    stress: Any = None
    n_simulate: int = 0
    n_errors: int = 0
    first_error: str | None = None
    exhausted: bool = False
    best_risk: float = math.inf
    best_action: Any = None
    best_label: str = ""
    last_obs: Any = None
    step_risks: dict = field(default_factory=dict)
    overtime_left: bool = True

    def start_step(self, stress: Any = None) -> None:
        """Forget the previous step's best candidate, restart the step's budget, set this step's stress test."""
        self.stress, self.best_risk, self.best_action, self.exhausted = stress, math.inf, None, False
        self.last_obs, self.step_risks, self.overtime_left = None, {}, True
        self.budget.start_step()

    def __call__(self, obs: Any, action: Any, label: str = "", overtime: bool = False) -> float | None:
        """The candidate's risk, or None when it is dropped or the budget is spent (then ``exhausted`` is set).

        ``overtime``: if the step's time is spent, still simulate this one candidate (once per step): a screen
        that took the whole budget must not leave the step with nothing confirmed."""
        if overtime and self.overtime_left and not self.budget.left() and self.budget.left(overtime=True):
            self.overtime_left, self.exhausted = False, False
            value = self._evaluate(obs, action, overtime=True)
            self.exhausted = True
        else:
            value = self._evaluate(obs, action)
        if label and not self.exhausted:
            self.step_risks[label] = math.inf if value is None else value
        if value is not None and value < self.best_risk:
            self.best_risk, self.best_action, self.best_label = value, action, label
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

    def _evaluate(self, obs: Any, action: Any, overtime: bool = False) -> float | None:
        result = self.simulate(obs, action, overtime)
        self.last_obs = None if result is None else result[0]
        if result is None or result[1] or rejected(result[2]):
            return None
        plain = risk(result[0])
        if not math.isfinite(plain):
            return None
        if self.stress is None:
            return plain
        try:
            combined = action + self.stress
        except Exception:
            return plain
        stressed = self.simulate(obs, combined)
        if stressed is None or rejected(stressed[2]):
            return plain
        value = STRESS_FAILURE_RISK if stressed[1] else risk(stressed[0])
        return max(plain, value if math.isfinite(value) else STRESS_FAILURE_RISK)


@dataclass
class SearchResult:
    """The chosen candidate and its risk (max rho, maintenance losses included)."""

    action: Any
    label: str
    risk: float
    n_candidates: int


def search(
    obs: Any, candidates: Iterable[tuple[str, Any]], evaluate: Evaluator, baseline_risk: float | None
) -> SearchResult | None:
    """Simulate ``(label, action)`` candidates in order; return the minimum-risk one that beats the baseline.

    ``baseline_risk`` is do-nothing's risk (None when do-nothing ends the game: then any valid candidate wins).
    The search stops early when the step's budget is spent: the best candidate simulated so far stands.
    """
    best: SearchResult | None = None
    n = 0
    for label, action in candidates:
        n += 1
        value = evaluate(obs, action, label)
        if evaluate.exhausted:
            break
        if value is not None and (best is None or value < best.risk):
            best = SearchResult(action, label, value, n)
    if best is None:
        return None
    best.n_candidates = n
    if baseline_risk is not None and best.risk >= baseline_risk:
        return None
    return best


def simulated_risk(obs: Any, action: Any) -> float | None:
    """Risk after ``action`` by one unbudgeted ``obs.simulate``, or None when the candidate is dropped."""
    return Evaluator()(obs, action)


# ---------------------------------------------------------------------------------------------------------------
# screen -> confirm: the batched power flow ranks every candidate, obs.simulate judges the best few
# ---------------------------------------------------------------------------------------------------------------
#: a contingency that diverges or splits the grid counts as this loading
LOST_CONTINGENCY_RHO = 3.0
#: a screened candidate whose risk is this much above the baseline it must beat is not simulated: the screen
#: reproduces simulate's max rho to ~1e-6 on the rows it models (benchmarks/screen.py), so it could not win
SCREEN_SKIP_MARGIN = 0.05


@dataclass
class Candidate:
    """One proposed action; ``table_index`` lets the screen reuse the table action's conversion; ``row`` is the
    table row it was proposed from (a stripped action keeps its row but not the conversion)."""

    label: str
    action: Any
    table_index: int | None = None
    row: int | None = None


def maintenance_risk(contingency: np.ndarray) -> np.ndarray:
    """Per row: the worst max rho over the losses of the lines due for maintenance (0 without any); a loss that
    diverges or splits the grid counts as :data:`LOST_CONTINGENCY_RHO`."""
    cont = np.asarray(contingency, dtype=np.float64)
    if cont.shape[1] == 0:
        return np.zeros(cont.shape[0])
    return np.where(np.isfinite(cont), cont, LOST_CONTINGENCY_RHO).max(axis=1)


@dataclass
class Screened:
    """What the screen said of each candidate: risk (NaN: not modelled; inf: game over), losses (MW), and the
    risk of losing the lines due for maintenance, kept to combine with the simulated max rho."""

    risk: np.ndarray
    losses: np.ndarray
    maint: np.ndarray

    def subset(self, keep: np.ndarray) -> Screened:
        """What was said of the candidates ``keep`` (indices), in that order."""
        return Screened(self.risk[keep], self.losses[keep], self.maint[keep])

    def confirmed(self, i: int, simulated: float) -> float:
        """Candidate ``i``'s risk once ``obs.simulate`` gave its own max rho: the worse of it and maintenance's."""
        return float(max(simulated, self.maint[i] if np.isfinite(self.maint[i]) else 0.0))


def screen_candidates(
    obs: Any, screen: Any, candidates: list[Candidate], due: list[int], next_dispatch: np.ndarray | None = None
) -> tuple[Screened, int]:
    """One batched power flow of every candidate, also under the loss of each line in ``due`` (maintenance
    within the horizon, the screen's answer to the simulate-path stress test); (what it says, rows power-flowed).

    ``next_dispatch``: do-nothing's simulated ``actual_dispatch`` while a target dispatch is set (the screen needs
    the next step's setpoints)."""
    actions, index = [c.action for c in candidates], [c.table_index for c in candidates]
    result = screen.score(obs, actions, index, due, next_dispatch=next_dispatch)
    maint = maintenance_risk(result.contingency_risk)
    risk = np.where(result.supported, np.maximum(result.risk, maint), np.nan)
    return Screened(risk, np.asarray(result.losses, np.float64), maint), int(result.n_rows)


def confirm(
    obs: Any,
    candidates: list[Candidate],
    screened: Screened,
    evaluate: Evaluator,
    baseline: float | None,
    n_confirm: int,
    first_k: int,
    loss_margin: float = 0.0,
) -> SearchResult | None:
    """Simulate the ``n_confirm`` best-screened candidates (those the screen shows losing to ``baseline`` by
    :data:`SCREEN_SKIP_MARGIN` or more excepted; then the rows the screen could not model among the first
    ``first_k``, in order); return the best confirmed one if its risk beats ``baseline``.

    A confirmed candidate's risk is its simulated max rho, or its screened maintenance loss when that is worse.
    Among those within ``loss_margin`` of the best, the one with the lowest screened losses wins.
    """
    risk = screened.risk
    modelled = np.flatnonzero(np.isfinite(risk))
    order = modelled[np.argsort(risk[modelled], kind="stable")][: max(0, n_confirm)]
    if baseline is not None:  # what the screen already shows losing to the baseline is not simulated
        order = order[risk[order] < baseline + SCREEN_SKIP_MARGIN]
    unmodelled = [i for i in range(min(first_k, len(candidates))) if np.isnan(risk[i])]
    picks: list[tuple[float, float, int]] = []
    for i in [*order, *unmodelled]:
        value = evaluate(obs, candidates[i].action, candidates[i].label, overtime=not picks)
        if value is not None:
            losses = screened.losses[i] if np.isfinite(screened.losses[i]) else math.inf
            picks.append((screened.confirmed(i, value), losses, int(i)))
        if evaluate.exhausted:
            break
    if not picks:
        return None
    best = min(p[0] for p in picks)
    risk, _, i = min((p for p in picks if p[0] <= best + loss_margin), key=lambda p: (p[1], p[0]))
    if baseline is not None and risk >= baseline:
        return None
    return SearchResult(candidates[i].action, candidates[i].label, risk, len(candidates))
