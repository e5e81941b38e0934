"""Search with the action set (SAS, paper section 4.1): simulate every candidate, keep the minimum-risk one.

Risk is the highest line loading (max rho) that ``obs.simulate`` predicts for the next step. A candidate is
dropped when the simulation raises, reports an illegal or ambiguous action or an exception, ends the game, or
yields a non-finite risk. The search returns the best candidate only when it beats doing nothing.

Two optional refinements of the risk (both off unless the model's config.json sets them, see ``RiskModel``):
overloaded lines weigh more the closer their overflow counter is to the disconnection limit, and a topology
in which the loss of one attackable line would split the grid pays a penalty.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass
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


@dataclass
class RiskModel:
    """The risk of a simulated observation: max rho, optionally refined.

    Args:
        overflow_weight: an overloaded line (rho > 1) counts as ``rho * (1 + overflow_weight * t / allowed)``
            where ``t`` is its overflow counter after the step (capped at ``allowed``). At the same loading, a
            line about to be disconnected by its protection is riskier than one that just went over.
        overflow_allowed: the environment's ``NB_TIMESTEP_OVERFLOW_ALLOWED``.
        islanding: counts the attackable lines whose loss alone would split the grid (``rules.Islanding``).
        fragility_penalty: added to the risk per such line.
    """

    overflow_weight: float = 0.0
    overflow_allowed: int = 2
    islanding: Any = None
    fragility_penalty: float = 0.0

    def __call__(self, sim_obs: Any) -> float:
        value = risk(sim_obs)
        if not math.isfinite(value):
            return value
        if self.overflow_weight and value > 1.0:
            rho = np.asarray(sim_obs.rho, dtype=np.float64)
            over = rho > 1.0
            timers = np.minimum(np.asarray(sim_obs.timestep_overflow)[over], self.overflow_allowed)
            value = float(np.max(rho[over] * (1.0 + self.overflow_weight * timers / self.overflow_allowed)))
        if self.islanding is not None and self.fragility_penalty:
            value += self.fragility_penalty * self.islanding.count(sim_obs)
        return value


def rejected(info: dict) -> bool:
    """The simulation refused or failed the action: illegal, ambiguous, or an exception inside grid2op."""
    return bool(info.get("is_illegal") or info.get("is_ambiguous") or info.get("exception"))


def simulated_risk(obs: Any, action: Any, score: Any = risk) -> float | None:
    """Risk after ``action`` by ``obs.simulate`` (scored by ``score``), or None when the candidate is dropped."""
    try:
        sim_obs, _, done, info = obs.simulate(action)
    except Exception as exc:  # a raising backend is a dropped candidate, never a crash
        logger.debug("simulate raised %r", exc)
        return None
    if done or rejected(info):
        return None
    value = score(sim_obs)
    return value if math.isfinite(value) else None


@dataclass
class Evaluator:
    """Counts simulate calls and applies the optional stress test (a line soon out for maintenance).

    With ``stress`` set, a candidate is also simulated combined with ``stress`` (the disconnection of the lines
    about to go into maintenance); its risk is the worse of the two, so a topology that only holds while those
    lines are in service loses. When the combination is not a legal single action (e.g. the candidate itself
    changes a line status), only the plain simulation counts. ``score`` turns a simulated observation into a
    risk (plain max rho, or a :class:`RiskModel`).
    """

    stress: Any = None
    score: Any = risk
    n_simulate: int = 0
    best_risk: float = math.inf
    best_action: Any = None

    def start_step(self, stress: Any = None) -> None:
        """Forget the previous step's best candidate and set this step's stress test."""
        self.stress, self.best_risk, self.best_action = stress, math.inf, None

    def __call__(self, obs: Any, action: Any) -> float | None:
        value = self._evaluate(obs, action)
        if value is not None and value < self.best_risk:
            self.best_risk, self.best_action = value, action
        return value

    def _evaluate(self, obs: Any, action: Any) -> float | None:
        self.n_simulate += 1
        plain = simulated_risk(obs, action, self.score)
        if plain is None or self.stress is None:
            return plain
        self.n_simulate += 1
        try:
            combined = action + self.stress
            sim_obs, _, done, info = obs.simulate(combined)
        except Exception:
            return plain
        if rejected(info):
            return plain
        stressed = STRESS_FAILURE_RISK if done else self.score(sim_obs)
        return max(plain, stressed if math.isfinite(stressed) else STRESS_FAILURE_RISK)


@dataclass
class SearchResult:
    action: Any
    label: str
    risk: float
    n_candidates: int


def search(
    obs: Any,
    candidates: Iterable[tuple[str, Any]],
    evaluate: Evaluator,
    baseline_risk: float | None,
    early_stop_risk: float | None = None,
) -> SearchResult | None:
    """Simulate ``(label, action)`` candidates in order; return the minimum-risk one that beats the baseline.

    ``baseline_risk`` is do-nothing's risk (None when do-nothing ends the game: then any valid candidate wins).
    With ``early_stop_risk``, the search stops at the first candidate whose risk is below it.
    """
    best: SearchResult | None = None
    n = 0
    for label, action in candidates:
        n += 1
        value = evaluate(obs, action)
        if value is None:
            continue
        if best is None or value < best.risk:
            best = SearchResult(action, label, value, n)
        if early_stop_risk is not None and value < early_stop_risk:
            break
    if best is None:
        return None
    best.n_candidates = n
    if baseline_risk is not None and best.risk >= baseline_risk:
        return None
    return best
