"""Risk: the one definition every stage of the agent uses (paper section 4.1: the search minimises max rho at t+1).

A candidate's risk is the highest line loading (max rho) after it, as ``obs.simulate`` or the screen predicts it for
the next step; a game over, a diverged power flow or a non-finite loading is infinitely risky. While lines are due
for maintenance within the horizon, the risk is the worse of that and the max rho under each outage they bring
(lines whose maintenance runs at the same time lost together; a topology that only holds while they are in service
loses); a loss that ends the game counts
:data:`GAME_OVER_CONTINGENCY`: worse than any loading a grid survives, but finite, so that a candidate surviving
it always wins and two that do not still compare by their own loading. Between candidates within a margin of the
lowest risk, the lower Joule losses win (the score pays for them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: max rho given to the loss of a line that splits the grid or diverges (maintenance contingencies)
GAME_OVER_CONTINGENCY = 3.0


def max_rho(rho: Any) -> float:
    """Max rho of one loading vector; empty or not all finite is infinite."""
    rho = np.asarray(rho, dtype=np.float64)
    if rho.size == 0 or not np.all(np.isfinite(rho)):
        return math.inf
    return float(rho.max())


def rows_max_rho(rho: np.ndarray) -> np.ndarray:
    """:func:`max_rho` of each row of a (rows, lines) matrix."""
    rho = np.asarray(rho, dtype=np.float64)
    top = rho.max(axis=-1, initial=-np.inf)
    return np.where(np.all(np.isfinite(rho), axis=-1) & (rho.shape[-1] > 0), top, np.inf)


def maintenance(contingency: np.ndarray) -> np.ndarray:
    """Per row, the worst max rho over the outages planned maintenance brings (0 without any; a loss that ends
    the game counts :data:`GAME_OVER_CONTINGENCY`); NaN where a loss was not modelled: that row's maintenance
    risk is then for ``obs.simulate`` to tell (:func:`stressed`), never a made-up number."""
    cont = np.asarray(contingency, dtype=np.float64)
    if cont.shape[1] == 0:
        return np.zeros(cont.shape[0])
    worst = np.where(np.isinf(cont), GAME_OVER_CONTINGENCY, cont).max(axis=1)
    return np.where(np.isnan(cont).any(axis=1), np.nan, worst)


def stressed(done: bool, rho: Any) -> float:
    """The maintenance risk of a simulation with the lines due disconnected: its max rho, or
    :data:`GAME_OVER_CONTINGENCY` when it ends the game or diverges."""
    value = max_rho(rho)
    return GAME_OVER_CONTINGENCY if done or not math.isfinite(value) else value


def combined(own: float, maintenance_risk: float) -> float:
    """A candidate's risk from its own max rho and its maintenance risk (NaN: not known, the own one stands)."""
    return float(own) if math.isnan(maintenance_risk) else float(max(own, maintenance_risk))


def pick(
    risks: list[float],
    losses: list[float],
    baseline: float | None,
    loss_margin: float,
) -> int | None:
    """The index of the winner among confirmed candidates: only those beating ``baseline`` (None: any) compete;
    among them, within ``loss_margin`` of the lowest risk, the lowest losses (NaN: unknown, last), then the lowest
    risk, then the first. None when none beats the baseline."""
    alive = [i for i, r in enumerate(risks) if baseline is None or r < baseline]
    if not alive:
        return None
    best = min(risks[i] for i in alive)
    near = [i for i in alive if risks[i] <= best + loss_margin]
    return min(near, key=lambda i: (math.inf if math.isnan(losses[i]) else losses[i], risks[i], i))
