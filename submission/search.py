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

    def left(self) -> bool:
        """True while another simulate call fits in the step's (and the episode's) budget."""
        if self.max_calls is not None and self.calls >= self.max_calls:
            return False
        if self.calls_left_in_episode is not None and self.calls_left_in_episode <= 0:
            return False
        return self.max_ms is None or self.elapsed_ms() < self.max_ms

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

    def start_step(self, stress: Any = None) -> None:
        """Forget the previous step's best candidate, restart the step's budget, set this step's stress test."""
        self.stress, self.best_risk, self.best_action, self.exhausted = stress, math.inf, None, False
        self.last_obs, self.step_risks = None, {}
        self.budget.start_step()

    def __call__(self, obs: Any, action: Any, label: str = "") -> float | None:
        """The candidate's risk, or None when it is dropped or the budget is spent (then ``exhausted`` is set)."""
        value = self._evaluate(obs, action)
        if label and not self.exhausted:
            self.step_risks[label] = math.inf if value is None else value
        if value is not None and value < self.best_risk:
            self.best_risk, self.best_action, self.best_label = value, action, label
        return value

    def simulate(self, obs: Any, action: Any) -> tuple[Any, bool, dict] | None:
        """One counted ``obs.simulate``; None when the budget is spent or the simulation raised."""
        if not self.budget.left():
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

    def _evaluate(self, obs: Any, action: Any) -> float | None:
        result = self.simulate(obs, action)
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
    """The chosen candidate: ``risk`` is its max rho (maintenance losses included), what thresholds read;
    ``score`` is what candidates are compared by (``risk`` plus the weighted attack overload; None: ``risk``)."""

    action: Any
    label: str
    risk: float
    n_candidates: int
    score: float | None = None

    @property
    def rank(self) -> float:
        return self.risk if self.score is None else self.score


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


@dataclass
class Candidate:
    """One proposed action; ``table_index`` lets the screen reuse the table action's conversion."""

    label: str
    action: Any
    table_index: int | None = None


@dataclass
class Contingencies:
    """The line losses each candidate is screened under, and how the risk weighs them.

    ``lines``: attack lines (connected) then lines due for maintenance; ``probability``: per attack line, how
    likely the opponent is to pick it (sums to 1 over the attack lines); ``n_attack``: how many of ``lines`` are
    attack lines; ``weight``: the risk adds ``weight`` times the expected overload (max rho above 1) after an
    attack. A line due for maintenance is certain to go: its loss counts like the step's own loading.
    """

    lines: list[int] = field(default_factory=list)
    probability: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_attack: int = 0
    weight: float = 0.0


def contingency_parts(contingency: np.ndarray, plan: Contingencies) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the worst max rho over the maintenance losses (0 without any), and the weighted expected attack
    overload (``weight`` x sum over attack lines of probability x max(0, rho - 1)). Non-finite contingencies (the
    loss diverges or splits the grid) count as :data:`LOST_CONTINGENCY_RHO`."""
    cont = np.asarray(contingency, dtype=np.float64)
    cont = np.where(np.isfinite(cont), cont, LOST_CONTINGENCY_RHO)
    maint = cont[:, plan.n_attack :].max(axis=1) if cont.shape[1] > plan.n_attack else np.zeros(cont.shape[0])
    attack = np.zeros(cont.shape[0])
    if plan.n_attack and plan.weight:
        overload = np.clip(cont[:, : plan.n_attack] - 1.0, 0.0, LOST_CONTINGENCY_RHO - 1.0)
        attack = plan.weight * (overload @ plan.probability)
    return maint, attack


def combined_risk(own: Any, maint: Any, attack: Any) -> Any:
    """The risk of SAS's search with contingencies: the worse of the step's own max rho and the loss of the lines
    due for maintenance, plus the expected attack overload (see :func:`contingency_parts`). With neither, plain
    max rho."""
    return np.maximum(own, maint) + attack


def attack_probabilities(obs: Any, lines: np.ndarray, normalization: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The connected attack lines and the opponent's odds of picking each: rho / rho_normalization, normalised
    (grid2op's ``WeightedRandomOpponent``); uniform when every weight is zero."""
    status = np.asarray(obs.line_status, dtype=bool)[lines]
    live = lines[status]
    if live.size == 0:
        return [], np.zeros(0)
    weight = np.asarray(obs.rho, dtype=np.float64)[live] / normalization[status]
    weight = np.where(np.isfinite(weight) & (weight > 0), weight, 0.0)
    total = weight.sum()
    return [int(x) for x in live], (weight / total if total > 0 else np.full(live.size, 1.0 / live.size))


@dataclass
class Screened:
    """What the screen said of each candidate: combined risk (NaN: not modelled), losses (MW), and the two
    contingency parts of :func:`contingency_parts`, kept to combine with the simulated max rho."""

    risk: np.ndarray
    losses: np.ndarray
    maint: np.ndarray
    attack: np.ndarray

    def confirmed(self, i: int, simulated: float) -> tuple[float, float]:
        """Candidate ``i``'s (risk, score) once ``obs.simulate`` gave its own max rho."""
        maint = self.maint[i] if np.isfinite(self.maint[i]) else 0.0
        attack = self.attack[i] if np.isfinite(self.attack[i]) else 0.0
        risk = float(max(simulated, maint))
        return risk, risk + float(attack)


def screen_candidates(
    obs: Any, screen: Any, candidates: list[Candidate], plan: Contingencies, next_dispatch: np.ndarray | None = None
) -> tuple[Screened, int]:
    """One batched power flow of every candidate; (what it says per candidate, rows power-flowed).

    ``next_dispatch``: do-nothing's simulated ``actual_dispatch`` while a target dispatch is set (the screen needs
    the next step's setpoints)."""
    actions, index = [c.action for c in candidates], [c.table_index for c in candidates]
    result = screen.score(obs, actions, index, plan.lines, next_dispatch=next_dispatch)
    maint, attack = contingency_parts(result.contingency_risk, plan)
    risk = np.where(result.supported, combined_risk(result.risk, maint, attack), np.nan)
    return Screened(risk, np.asarray(result.losses, np.float64), maint, attack), int(result.n_rows)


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
    """Simulate the ``n_confirm`` best-screened candidates (then the rows the screen could not model among the
    first ``first_k``, in order); return the best confirmed one if its score beats ``baseline``.

    A confirmed candidate's score is its simulated max rho combined with its screened contingencies. Among those
    within ``loss_margin`` of the best, the one with the lowest screened losses wins.
    """
    risk = screened.risk
    modelled = np.flatnonzero(np.isfinite(risk))
    order = modelled[np.argsort(risk[modelled], kind="stable")][: max(0, n_confirm)]
    unmodelled = [i for i in range(min(first_k, len(candidates))) if np.isnan(risk[i])]
    picks: list[tuple[float, float, int, float]] = []
    for i in [*order, *unmodelled]:
        value = evaluate(obs, candidates[i].action, candidates[i].label)
        if evaluate.exhausted:
            break
        if value is not None:
            losses = screened.losses[i] if np.isfinite(screened.losses[i]) else math.inf
            risk, score = screened.confirmed(i, value)
            picks.append((score, losses, int(i), risk))
    if not picks:
        return None
    best = min(p[0] for p in picks)
    score, _, i, risk = min((p for p in picks if p[0] <= best + loss_margin), key=lambda p: (p[1], p[0]))
    if baseline is not None and score >= baseline:
        return None
    return SearchResult(candidates[i].action, candidates[i].label, risk, len(candidates), score)
