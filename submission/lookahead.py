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


def _persisted_env(obs: Any, steps: int) -> Any:
    """grid2op's own step model from ``obs`` for ``steps`` steps, on the next step's forecast injections held
    (``obs.get_env_from_external_forecasts``); raises when grid2op cannot make it."""
    arrays = obs.get_forecast_arrays()[:4]  # load_p, load_q, prod_p, prod_v: row 0 now, the last t+1
    held = [np.repeat(np.asarray(a)[-1:], steps + 1, axis=0) for a in arrays]
    return obs.get_env_from_external_forecasts(*held, with_maintenance=True)


def clears_after(obs: Any, first: Any, seconds: list) -> tuple[bool | None, int]:
    """Whether some action of ``seconds``, played the step after ``first``, leaves no line overloaded (max rho
    < 1, not illegal, the game on), in grid2op's own step model on persisted injections; None when it cannot be
    told. Also the number of steps played."""
    try:
        env = _persisted_env(obs, 2)
    except Exception as exc:
        logger.warning("end game: no forecast environment (%r)", exc)
        return None, 0
    played = 0
    try:
        for second in seconds:
            env.reset()
            _, _, done, info = env.step(first)
            played += 1
            if done or info.get("is_illegal") or info.get("is_ambiguous"):
                return False, played
            after, _, done, info = env.step(second)
            played += 1
            if not done and not (info.get("is_illegal") or info.get("is_ambiguous")) and after.rho.max() < 1.0:
                return True, played
        return False, played
    except Exception as exc:
        logger.warning("end game: a rollout raised (%r)", exc)
        return None, played
    finally:
        env.close()


def steps_survived(obs: Any, actions: list, horizon: int) -> tuple[list[int | None], int]:
    """Per action, the steps the grid lasts within ``horizon`` when it is played now and nothing after, in grid2op's
    own step model (``obs.get_env_from_external_forecasts``: overflow counters, protections, cooldowns,
    maintenance as the observation announces it) on the next step's forecast injections held for the horizon
    (persistence; never the chronics' future); ``horizon`` when it lasts them all. None for every action when the
    forecast environment cannot be made. Also the number of steps played (each one power flow)."""
    try:
        env = _persisted_env(obs, horizon)
    except Exception as exc:  # a grid2op without forecast environments, or a failed one: nothing to tell
        logger.warning("end game: no forecast environment (%r)", exc)
        return [None] * len(actions), 0
    survived: list[int | None] = []
    played = 0
    try:
        for action in actions:
            env.reset()
            steps, done, first = 0, False, action
            while not done and steps < horizon:
                _, _, done, info = env.step(first)
                first = env.action_space({})
                steps, played = steps + 1, played + 1
                if info.get("is_illegal") or info.get("is_ambiguous"):
                    steps = None
                    break
            # the episode of the forecast environment ends after the horizon's last row: that is not a game over
            survived.append(steps if steps is None or not done or steps < horizon else horizon)
    except Exception as exc:
        logger.warning("end game: a rollout raised (%r)", exc)
        survived = [None] * len(actions)
    finally:
        env.close()
    return survived, played
