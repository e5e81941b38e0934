"""Look-ahead (issue 23): judge a candidate by the next ``H`` steps, not by the next five minutes.

What loses track-1 episodes is rarely visible at t+1: a corrective action whose overloads trip lines a few steps
later, a topology that an attack on the corridor splits. The value of a candidate is the expected number of steps
the grid survives within the horizon (``submission/risk.py``, :func:`~submission.risk.expected_survival`), from two
screens of it on the next step's forecast (the injections held there: persistence, never the chronics' future):

- as it is, and after losing each line the opponent may attack (grid2op's protections of one step), and
- *persisted*: every overload left to last until the protections trip it, solved again until nothing trips (what
  the grid comes to if nobody acts), again with and without each attack.

A scenario the persisted cascade survives counts ``H`` steps; one it does not counts the steps the protections
leave (``NB_TIMESTEP_OVERFLOW_ALLOWED``), or 0 when the first power flow already ends the game. Attacks are weighted
as grid2op's ``WeightedRandomOpponent`` draws them (p ∝ rho / rho_normalization among the connected attackable
lines), one attack per attack period: the odds that one falls within the horizon are ``H / period``. The
opponent's settings are read from the environment when the agent is built (:meth:`Threat.from_env`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Threat:
    """The opponent as the look-ahead weighs it: the lines it may attack, its normalisation, its period (steps)."""

    lines: np.ndarray
    normalization: np.ndarray
    period: int

    @classmethod
    def from_env(cls, env: Any) -> Threat | None:
        """The threat of ``env``'s opponent (grid2op's ``env.get_kwargs()``), or None without one that attacks
        lines (no opponent, no budget, or settings this reading does not know)."""
        try:
            kwargs = env.get_kwargs()
            settings = kwargs.get("kwargs_opponent") or {}
            names = list(settings.get("lines_attacked") or [])
            budget = float(kwargs.get("opponent_budget_per_ts") or 0.0) + float(
                kwargs.get("opponent_init_budget") or 0.0
            )
            if not names or budget <= 0.0:
                return None
            index = {name: i for i, name in enumerate(env.name_line)}
            lines = np.array([index[name] for name in names], dtype=np.int64)
            norm = np.asarray(settings.get("rho_normalization") or np.ones(len(names)), dtype=np.float64)
            period = int(settings.get("attack_period") or kwargs.get("opponent_attack_cooldown") or 0)
            if norm.shape != lines.shape or period <= 0 or np.any(norm <= 0):
                raise ValueError(f"lines {names}, rho_normalization {norm.tolist()}, period {period}")
            return cls(lines, norm, period)
        except Exception as exc:  # an opponent this reading does not know is not weighed, and says so
            logger.warning("look-ahead: the opponent's settings cannot be read (%r); attacks are not weighed", exc)
            return None

    def odds(self, obs: Any) -> np.ndarray:
        """The chance of each attackable line to be the one attacked: rho / normalisation among connected ones."""
        rho = np.asarray(obs.rho, dtype=np.float64)[self.lines]
        weight = np.where(np.asarray(obs.line_status, dtype=bool)[self.lines] & np.isfinite(rho), rho, 0.0)
        weight = np.maximum(weight, 0.0) / self.normalization
        total = weight.sum()
        return weight / total if total > 0 else weight


@dataclass(frozen=True)
class Horizon:
    """How far the look-ahead looks: ``steps`` (H), the steps an overload may last (``allowed``), the threat."""

    steps: int
    allowed: int
    threat: Threat | None

    def attack_chance(self) -> float:
        """The odds that the opponent's next attack falls within the horizon."""
        return 0.0 if self.threat is None else min(1.0, self.steps / self.threat.period)

    def lines(self, obs: Any) -> tuple[list[int], np.ndarray]:
        """The attackable lines to screen (connected ones) and their odds."""
        if self.threat is None:
            return [], np.zeros(0)
        odds = self.threat.odds(obs)
        keep = odds > 0
        return [int(x) for x in self.threat.lines[keep]], odds[keep]
