"""The opponent the agent prepares for, read from the environment at load, and when its next attack can come.

grid2op's ``WeightedRandomOpponent`` (the L2RPN 2020 track-1 opponent) attacks once in each ``attack_period``-step
window of an episode, at a step drawn uniformly in the window, one of its lines drawn with odds ρ /
``rho_normalization`` among those connected; the line stays out ``attack_duration`` steps. :class:`Opponent` holds
those settings (from the environment's own opponent description, never hard-coded); :class:`Watch` follows an
episode and says whether the current window's attack is still to come (after it, none until the next window).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: the opponent classes whose attack rule :class:`Opponent` models
WEIGHTED = "WeightedRandomOpponent"


@dataclass(frozen=True)
class Opponent:
    """An attack-window opponent: the lines it attacks, their odds' normalisation, its window and duration."""

    lines: np.ndarray
    normalization: np.ndarray
    period: int
    duration: int

    @classmethod
    def from_env(cls, env: Any) -> Opponent | None:
        """The environment's opponent when it is a ``WeightedRandomOpponent`` with a budget; None otherwise (no
        opponent, or one whose rule this agent does not model)."""
        kind = getattr(env, "_opponent_class", None)
        kwargs = getattr(env, "_kwargs_opponent", None) or {}
        if kind is None or getattr(kind, "__name__", "") != WEIGHTED or "lines_attacked" not in kwargs:
            return None
        budget = (float(getattr(env, name, 0.0)) for name in ("_opponent_init_budget", "_opponent_budget_per_ts"))
        if max(budget) <= 0:
            return None
        names = list(np.asarray(env.name_line))
        missing = [n for n in kwargs["lines_attacked"] if n not in names]
        if missing:
            raise ValueError(f"the opponent attacks lines {missing} that the grid does not have")
        lines = np.array([names.index(n) for n in kwargs["lines_attacked"]], dtype=int)
        norm = np.asarray(kwargs.get("rho_normalization", np.ones(lines.size)), dtype=np.float64)
        if norm.shape != lines.shape or not np.all(norm > 0):
            raise ValueError(f"the opponent's rho_normalization {norm.tolist()} does not fit its {lines.size} lines")
        period, duration = int(kwargs["attack_period"]), int(getattr(env, "_opponent_attack_duration", 0))
        if period <= 0 or duration <= 0:
            return None
        return cls(lines, norm, period, duration)

    def odds(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """(connected attackable lines, the probability that an attack now takes each), as the opponent draws."""
        status = np.asarray(obs.line_status, dtype=bool)[self.lines]
        lines, weight = self.lines[status], np.asarray(obs.rho, dtype=np.float64)[self.lines[status]]
        weight = np.where(np.isfinite(weight), weight, 0.0) / self.normalization[status]
        total = float(weight.sum())
        return lines, (weight / total if total > 0 else np.zeros(lines.size))

    def row_odds(self, rho: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """Per row of ``rho`` (rows x grid lines: a candidate's flows), the odds of each of ``lines`` (attackable
        and connected) as the opponent would draw them on those flows; a row without finite flows gets zeros."""
        position = {int(line): i for i, line in enumerate(self.lines)}
        norm = self.normalization[[position[int(line)] for line in lines]]
        weight = np.atleast_2d(np.asarray(rho, dtype=np.float64))[:, lines] / norm
        weight = np.where(np.isfinite(weight), weight, 0.0)
        total = weight.sum(axis=1, keepdims=True)
        return np.divide(weight, total, out=np.zeros_like(weight), where=total > 0)


class Watch:
    """Follows one episode, one observation a step: whether the current window's attack has come yet."""

    def __init__(self, opponent: Opponent) -> None:
        self.opponent = opponent
        self.reset()

    def reset(self) -> None:
        self.step, self.attacked_window, self._status = -1, -1, None
        #: per attack line, (how far the best table topology lowers max rho after its loss, the step it was
        #: measured, the topology it was measured on): the guard's remedy gains (config ``guard_remedy``)
        self.gains: dict[int, tuple[float, int, bytes]] = {}

    def update(self, obs: Any) -> None:
        """Record this step's observation: an attackable line connected before, now out with the attack's
        cooldown and not in maintenance, is the opponent's attack."""
        self.step += 1
        status = np.asarray(obs.line_status, dtype=bool)
        if self._status is not None and self._status.shape == status.shape:
            lost = self.opponent.lines[self._status[self.opponent.lines] & ~status[self.opponent.lines]]
            cooldown = np.asarray(obs.time_before_cooldown_line)[lost]
            maintenance = np.asarray(obs.time_next_maintenance)[lost] == 0
            if np.any((cooldown >= self.opponent.duration - 1) & ~maintenance):
                self.attacked_window = (self.step - 1) // self.opponent.period
        self._status = status.copy()

    @property
    def pending(self) -> bool:
        """The current window's attack is still to come."""
        return self.step >= 0 and self.attacked_window < self.step // self.opponent.period
