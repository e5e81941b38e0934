"""The agent's scorer: what is known of each candidate before ``obs.simulate`` judges it (../shared/DESIGN.md).

The scorer is pluggable. :class:`ScreenScorer` runs the screen (``submission/screen.py``: one batched lightsim2grid
power flow of every candidate on the next step's forecast, also under each outage planned maintenance brings).
:class:`NullScorer` models nothing: every candidate goes to simulate, which makes the agent the paper's search
(without lightsim2grid, or with config ``"screen": false``) through the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import risk


@dataclass
class Candidate:
    """One proposed action. ``table_index`` lets the screen reuse the table action's conversion; ``row`` is the
    table row it was proposed from (a stripped action keeps its row but not the conversion)."""

    label: str
    action: Any
    table_index: int | None = None
    row: int | None = None


@dataclass
class Scored:
    """What the scorer says of each candidate: ``risk`` (:mod:`submission.risk`, maintenance included; NaN: not
    modelled, inf: game over), ``losses`` (MW; NaN: unknown), ``maint`` (the maintenance risk; NaN: not modelled,
    simulate's stress test tells it when the candidate is confirmed)."""

    risk: np.ndarray
    losses: np.ndarray
    maint: np.ndarray

    @classmethod
    def unknown(cls, n: int) -> Scored:
        return cls(np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan))

    def subset(self, keep: np.ndarray) -> Scored:
        """What was said of the candidates ``keep`` (indices), in that order."""
        return Scored(self.risk[keep], self.losses[keep], self.maint[keep])


class NullScorer:
    """Models nothing: every candidate is unknown and goes to ``obs.simulate``."""

    def score(self, obs: Any, candidates: list[Candidate], due: list[tuple[int, ...]], **_: Any) -> tuple[Scored, int]:
        return Scored.unknown(len(candidates)), 0


class ScreenScorer:
    """The screen as a scorer: risk, losses and maintenance risk from one batched power flow."""

    def __init__(self, screen: Any) -> None:
        self.screen = screen

    def score(
        self,
        obs: Any,
        candidates: list[Candidate],
        due: list[tuple[int, ...]],
        next_dispatch: np.ndarray | None = None,
        approximate_redispatch: bool = False,
    ) -> tuple[Scored, int]:
        """(what the screen says of ``candidates``, rows power-flowed). ``due``: the outages planned maintenance
        brings; ``next_dispatch``: do-nothing's simulated ``actual_dispatch`` while a dispatch runs;
        ``approximate_redispatch``: rank shifts under a running dispatch as if grid2op played them as asked."""
        actions, table_index = [c.action for c in candidates], [c.table_index for c in candidates]
        result = self.screen.score(
            obs, actions, table_index, due, next_dispatch=next_dispatch, approximate_redispatch=approximate_redispatch
        )
        maint = risk.maintenance(result.contingency_risk)
        # a modelled row whose maintenance losses were not all modelled is ranked on its own max rho; confirming it
        # runs simulate's stress test for them (``maint`` stays NaN)
        value = np.where(result.supported, np.fmax(result.risk, maint), np.nan)
        return Scored(value, np.asarray(result.losses, np.float64), maint), int(result.n_rows)
