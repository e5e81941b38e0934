"""SAS's search with the screen (issue 8; ../shared/DESIGN.md, "screen -> confirm"), the half of
:class:`submission.agent.SASAgent` that runs when lightsim2grid is there and config ``"screen"`` is on.

The way is one-directional: candidate sources propose (the safety rules' reconnections, reverts and unwinds, the
policy's ranking of the table, generation shifts, unitary topologies when lost), the screen scores them all in one
batched power flow (``submission/screen.py``), ``obs.simulate`` confirms the best (``search.confirm``), the agent
picks. ``ScreenedSearch`` is a mixin: it reads the agent's configuration and counters (``screen``, ``evaluate``,
``table``, ``policy``, the thresholds) and adds no state of its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from . import redispatch, rules
from .policy import top_k
from .search import Candidate, Screened, SearchResult, confirm, screen_candidates


class ScreenedSearch:
    """The screened decisions of :class:`submission.agent.SASAgent` (see the module docstring)."""

    def _due(self, obs: Any) -> list[int]:
        """The connected lines due for maintenance within the horizon: each candidate is screened under their loss."""
        t = np.asarray(obs.time_next_maintenance)
        due = (t > 0) & (t <= self.maintenance_horizon) & np.asarray(obs.line_status, dtype=bool)
        return [int(x) for x in np.flatnonzero(due)]

    def _screen(self, obs: Any, candidates: list[Candidate], plan: list[int]) -> Screened:
        screened, rows = screen_candidates(obs, self.screen, candidates, plan, self._next_dispatch)
        self.n_screened += rows
        self.step_screened += rows
        return screened

    def _decide_screened(self, obs: Any) -> tuple[Any, str, float | None]:
        """Do-nothing is screened first; only a step the screen does not call safe pays for simulating it."""
        asp, plan = self.action_space, self._due(obs)
        self._next_dispatch = None
        if np.any(np.abs(obs.target_dispatch) > 1e-7) or np.any(np.abs(obs.actual_dispatch) > 1e-7):
            # under redispatch the next step's setpoints are grid2op's to compute: one simulation tells them
            dn_sim = self.evaluate(obs, self.do_nothing, "do-nothing")
            last = self.evaluate.last_obs
            self._next_dispatch = None if last is None else np.asarray(last.actual_dispatch, dtype=np.float64)
        else:
            dn_sim = None
        dn = self._screen(obs, [Candidate("do-nothing", self.do_nothing)], plan)
        maint = float(dn.maint[0]) if np.isfinite(dn.maint[0]) else 0.0
        rho = np.asarray(obs.rho, dtype=np.float64)
        # the screen calls the step quiet: its own loading and the forecast's, maintenance included, are low
        quiet = bool(np.isfinite(dn.risk[0]) and np.all(np.isfinite(rho)) and rho.max(initial=0.0) < self.rho_threshold)
        quiet = quiet and float(dn.risk[0]) < self.rho_threshold
        if dn_sim is None and not quiet:
            dn_sim = self.evaluate(obs, self.do_nothing, "do-nothing")
        if dn_sim is not None or not quiet:
            quiet = not rules.needs_action(obs, None if dn_sim is None else max(dn_sim, maint), self.rho_threshold)
        reconnect = [Candidate(lb, a) for lb, a in rules.reconnections(obs, asp, self.maintenance_horizon)]
        if quiet:
            found = self._safe_step_screened(obs, reconnect, plan, float(dn.losses[0]))
        else:
            dn_risk = None if dn_sim is None else dn.confirmed(0, dn_sim)
            found = self._act_on_risk_screened(obs, reconnect, plan, dn_risk)
        if found:
            return found.action, found.label, found.risk
        return self.do_nothing, "do-nothing", dn_sim

    def _confirm(
        self,
        obs: Any,
        candidates: list,
        plan: list[int],
        baseline: float | None,
        first_k: int = 0,
        keep: Callable[[Screened], np.ndarray] | None = None,
    ) -> SearchResult | None:
        """Screen ``candidates``, then confirm the best (``keep``: a filter of what was screened, indices to keep)."""
        if not candidates or self.evaluate.exhausted:
            return None
        screened = self._screen(obs, candidates, plan)
        if keep is not None:
            kept = keep(screened)
            candidates, screened = [candidates[i] for i in kept], screened.subset(kept)
        return confirm(obs, candidates, screened, self.evaluate, baseline, self.n_confirm, first_k, self.loss_margin)

    def _safe_step_screened(self, obs: Any, reconnect: list, plan: list[int], dn_losses: float) -> SearchResult | None:
        """Reconnect the best line, else (loadings low) the best revert, else unwind redispatch, else (with
        ``loss_topology_gain``) a topology that lowers the losses: each screened, the best confirmed, played only
        below the threshold (the revert threshold for the last three)."""
        found = self._confirm(obs, reconnect, plan, self.rho_threshold, first_k=len(reconnect))
        if found is None and float(np.nanmax(obs.rho)) < self.revert_rho:
            found = self._revert_screened(obs, plan, dn_losses)
            if found is None and self.redispatch:
                unwind = [Candidate(label, action) for label, action in redispatch.unwind(obs, self.action_space)]
                found = self._confirm(obs, unwind, plan, self.revert_rho, first_k=len(unwind))
            if found is None and self.loss_topology_gain is not None and np.isfinite(dn_losses):
                found = self._lower_losses(obs, plan, dn_losses)
        return found

    def _lower_losses(self, obs: Any, plan: list[int], dn_losses: float) -> SearchResult | None:
        """A quiet step with nothing else to play: among the policy's top-K, the table topologies whose screened
        Joule losses are below do-nothing's by ``loss_topology_gain`` MW or more and whose screened risk stays
        below the revert threshold; the ``confirm`` lowest-loss of them are confirmed, the best played below the
        revert threshold (the score pays for the losses: see README, "Track 2")."""
        limit = dn_losses - self.loss_topology_gain

        def keep(screened: Screened) -> np.ndarray:
            risk, losses = screened.risk, screened.losses
            ok = np.flatnonzero(np.isfinite(risk) & (risk < self.revert_rho) & np.isfinite(losses) & (losses <= limit))
            return ok[np.argsort(losses[ok], kind="stable")][: self.n_confirm]

        table = self._table_candidates(obs, top_k(self.policy.scores(obs), self.k))
        return self._confirm(obs, table, plan, self.revert_rho, keep=keep)

    def _table_candidates(self, obs: Any, ranking: np.ndarray) -> list[Candidate]:
        """The table actions of ``ranking`` the rules allow, in that order; a stripped action (disconnected
        elements) is not the table's, so the screen converts it anew."""
        candidates = []
        for index, action in rules.table_rows(obs, self.table, ranking, self.action_space):
            reuse = index if action is self.table[index] else None
            candidates.append(Candidate(rules.table_label(index), action, reuse, index))
        return candidates

    def _revert_screened(self, obs: Any, plan: list[int], dn_losses: float) -> SearchResult | None:
        """The best revert to the reference topology below the revert threshold; with ``revert_loss_margin``, only
        among those whose screened Joule losses exceed do-nothing's by at most the margin (a revert the screen
        cannot model stays a candidate): a topology the search played that also lowered the losses is kept."""
        reverts = [Candidate(label, action) for label, action in rules.reverts(obs, self.action_space)]
        keep = None
        if self.revert_loss_margin is not None and np.isfinite(dn_losses):
            limit = dn_losses + self.revert_loss_margin

            def keep(screened: Screened) -> np.ndarray:
                return np.flatnonzero(~(np.isfinite(screened.losses) & (screened.losses > limit)))

        return self._confirm(obs, reverts, plan, self.revert_rho, first_k=len(reverts), keep=keep)

    def _act_on_risk_screened(
        self, obs: Any, reconnect: list, plan: list[int], dn_risk: float | None
    ) -> SearchResult | None:
        """Reconnections and the policy's top-K screened, the best confirmed (the rows the screen cannot model
        are simulated); while the best leaves max rho at ``widen_rho`` or above, the rest of the table the same
        way (``widen_rho`` 0: the whole table at once; null: never); when lost, unitary topologies near the
        overloaded lines; then generation shifts on top of the best."""
        asp = self.action_space
        self.n_searches += 1
        ranking = top_k(self.policy.scores(obs), len(self.table))
        top = set(int(i) for i in ranking[: self.k])
        first, rest = list(reconnect), []
        for candidate in self._table_candidates(obs, ranking):
            (first if candidate.row in top else rest).append(candidate)
        n_top = len(first)  # the rows the screen cannot model are simulated only among these
        if self.widen_rho is not None and self.widen_rho <= 0:  # the whole table at once
            first, rest = first + rest, []
        found = self._confirm(obs, first, plan, dn_risk, first_k=n_top)
        widen = self.widen_rho is not None and (found is None or found.risk >= self.widen_rho)
        if rest and widen and not self.evaluate.exhausted:
            # the action set leaves the grid loaded: the rest of the table (the paper's K = N)
            found = self._confirm(obs, rest, plan, found.risk if found else dn_risk) or found
        if self.unitary is not None and dn_risk is None and (found is None or found.risk >= 1.0):
            over = np.flatnonzero(np.asarray(obs.rho) >= 1.0)
            subs = rules.neighbourhood(obs, asp, over if over.size else np.array([int(np.argmax(obs.rho))]))
            unitary = [Candidate(label, action) for label, action in self.unitary.candidates(obs, subs)]
            found = self._confirm(obs, unitary, plan, found.risk if found else None) or found
        if self.redispatch and (found is None or found.risk >= self.rho_threshold) and not self.evaluate.exhausted:
            base = found or SearchResult(self.do_nothing, "do-nothing", math.inf if dn_risk is None else dn_risk, 0)
            # lost (do-nothing ends the game), or with ``shift_confirm``: rank shifts under a running dispatch
            # approximately rather than simulate them all
            lost = dn_risk is None
            self.screen.approximate_redispatch = lost or self.shift_confirm is not None
            ranked_only = self.shift_confirm is not None and not lost and self._next_dispatch is not None
            try:
                found = self._shift_screened(obs, plan, base, self.shift_confirm if ranked_only else self.n_confirm)
            finally:
                self.screen.approximate_redispatch = False
        return found

    def _shift_screened(self, obs: Any, plan: list[int], base: SearchResult, n_confirm: int) -> SearchResult | None:
        """Every single shift on top of ``base`` screened and the best ``n_confirm`` confirmed (``shift_confirm``
        when a dispatch runs and the grid is not lost: the screen ranks those only approximately); then the
        best-screened disjoint shifts combined (two, then three), screened and confirmed. The lowest risk wins."""
        shifts = list(redispatch.shifts(obs, self.action_space, base))
        candidates = [Candidate(label, action) for label, action, _ in shifts]
        if not candidates or self.evaluate.exhausted:
            return base if math.isfinite(base.risk) else None
        screened = self._screen(obs, candidates, plan)
        # shifts the screen cannot model (a dispatch under way, not ranked approximately) are all simulated
        n = len(candidates)
        single = confirm(obs, candidates, screened, self.evaluate, base.risk, n_confirm, n, self.loss_margin)
        best = single or base
        ranked = np.where(np.isfinite(screened.risk), screened.risk, self._confirmed_risks(candidates))
        combos = redispatch.combinations(shifts, ranked)
        if combos:
            combined = [Candidate(label, action) for label, action in combos]
            found = self._confirm(obs, combined, plan, best.risk, first_k=len(combined))
            best = found or best
        return best if math.isfinite(best.risk) else None

    def _confirmed_risks(self, candidates: list[Candidate]) -> np.ndarray:
        """The risks this step's simulations gave ``candidates`` (inf where not simulated or dropped)."""
        known = self.evaluate.step_risks
        return np.array([known.get(c.label, math.inf) for c in candidates], dtype=np.float64)
