"""SAS's decision pipeline (paper section 4.1; ../shared/DESIGN.md "data flow"): one way through, one path.

Candidate sources propose (the safety rules' reconnections, reverts and unwinds; the policy's ranking of the table,
the action set first; generation shifts on top of the best; on quiet steps, topologies that lower the losses), the
scorer scores them all at once (``submission/scorer.py``: the screen, or nothing), ``search.confirm`` simulates the
best and picks. With the :class:`~submission.scorer.NullScorer` every candidate is simulated: the paper's search,
through the same stages. Data goes one way: no stage calls back into an earlier one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import redispatch, risk, rules
from .policy import top_k
from .scorer import Candidate, Scored
from .search import Confirmed, Evaluator, SearchResult, confirm
from .threat import Watch


@dataclass(frozen=True)
class Settings:
    """The config keys the pipeline reads (``submission/config.py`` documents each)."""

    k: int
    rho_threshold: float
    revert_rho: float
    maintenance_horizon: int
    redispatch: bool
    n_confirm: int
    widen_rho: float | None
    loss_margin: float
    revert_loss_margin: float | None
    loss_topology_gain: float | None
    shift_confirm: int | None
    guard_limit: float | None
    guard_rho: float
    guard_gain: float
    guard_remedy: float | None

    @classmethod
    def from_config(cls, config: dict, table_size: int) -> Settings:
        def maybe(key: str, kind: type) -> Any:
            return None if config[key] is None else kind(config[key])

        return cls(
            table_size if config["k"] is None else int(config["k"]), float(config["rho_threshold"]),
            float(config["revert_rho"]), int(config["maintenance_horizon"]), bool(config["redispatch"]),
            int(config["confirm"]), maybe("widen_rho", float), float(config["loss_margin"]),
            maybe("revert_loss_margin", float), maybe("loss_topology_gain", float), maybe("shift_confirm", int),
            maybe("guard_limit", float), float(config["guard_rho"]), float(config["guard_gain"]),
            maybe("guard_remedy", float),
        )  # fmt: skip


@dataclass
class Step:
    """One observation as the stages see it: the outages maintenance brings soon, the next step's dispatch (while one
    runs), do-nothing's confirmed risk (None: it ends the game, or it was not simulated on a quiet step) and
    screened losses, whether the step is quiet (no line at or above the threshold, now or after do-nothing), how
    far each generator's schedule moved since the last step (None on an episode's first) and do-nothing's screened
    risk (NaN: the scorer cannot model it)."""

    obs: Any
    due: list[tuple[int, ...]]
    next_dispatch: np.ndarray | None
    do_nothing: float | None
    losses: float
    quiet: bool
    schedule_move: np.ndarray | None
    risk: float


#: above the revert threshold, a loss-lowering move's simulated max rho may exceed do-nothing's screened one by this
LOSS_TOLERANCE = 1e-3
#: the outlook's day in steps: a later step's injections are the current ones plus how they moved a day before
OUTLOOK_DAY = 288
#: the steps ahead (1, 2 and 3 hours) on whose outlook a loaded quiet step's loss-lowering move must hold
OUTLOOK_STEPS = (12, 24, 36)
#: the guard screens shifts under the losses whose max rho is within this of ``guard_limit`` or above
GUARD_BAND = 0.15
#: a guard shift may leave a watched loss this much above do-nothing's (or the limit) and still qualify
GUARD_TOLERANCE = 1e-3
#: a line's remedy gain (config ``guard_remedy``) is measured again after this many steps, or when the topology or
#: the line status changes
REMEDY_STEPS = 12


def day_ahead(now: tuple, day_before: tuple, then: tuple, pmax: np.ndarray) -> tuple:
    """One step of the outlook (:meth:`Pipeline.outlook`): the injections (generator schedules, load p, load q)
    ``now`` plus how they moved from ``day_before`` (a day before now) to ``then`` (a day before the step ahead), the
    schedules kept within [0, ``pmax``]. Arrays of any leading shape (the benchmark passes whole weeks)."""
    gen, load_p, load_q = (x + t - b for x, t, b in zip(now, then, day_before, strict=True))
    return np.clip(gen, 0.0, pmax), load_p, load_q


def dispatching(obs: Any) -> bool:
    """A redispatch is running: some generator's target or actual dispatch is not zero (the next step's setpoints
    are then grid2op's optimiser's, which only a simulation tells)."""
    return bool(np.any(np.abs(obs.target_dispatch) > 1e-7) or np.any(np.abs(obs.actual_dispatch) > 1e-7))


def next_dispatch(obs: Any, do_nothing: Any) -> np.ndarray | None:
    """The next step's ``actual_dispatch`` the screen needs while a dispatch runs (do-nothing's simulation tells
    it); None while none runs. For tools outside an act(): :meth:`Pipeline.begin` spends its budget on it."""
    if not dispatching(obs):
        return None
    return np.asarray(obs.simulate(do_nothing)[0].actual_dispatch, dtype=np.float64)


class Pipeline:
    """The stages of one act(), on one scorer and one :class:`~submission.search.Evaluator` (the step's budget)."""

    def __init__(
        self,
        action_space: Any,
        table: Any,
        policy: Any,
        settings: Settings,
        scorer: Any,
        evaluate: Evaluator,
        watch: Watch | None = None,
    ) -> None:
        self.space, self.table, self.policy, self.settings = action_space, table, policy, settings
        self.scorer, self.evaluate, self.watch = scorer, evaluate, watch
        self.do_nothing = action_space({})
        self.n_screened = self.step_screened = 0
        self.reset()

    def reset(self) -> None:
        """Start of an episode: forget the last step's generator schedule and the injections seen."""
        self.n_screened, self.schedule = 0, None
        self.history: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # -- the step's state -------------------------------------------------------------------------------------------
    def begin(self, obs: Any) -> Step:
        """Do-nothing scored first: a step the scorer calls quiet pays no simulation. While a dispatch runs,
        do-nothing is simulated first (inside the budget): the next step's setpoints are grid2op's to compute."""
        s, dn = self.settings, [Candidate("do-nothing", self.do_nothing)]
        if self.watch is not None:
            self.watch.update(obs)
        due, next_dispatch, simulated = rules.due_lines(obs, s.maintenance_horizon), None, None
        self.evaluate.stress = rules.maintenance_stress(self.space, due)
        if dispatching(obs):
            simulated = self.evaluate(obs, self.do_nothing, maintenance=0.0)  # its maintenance risk: below
            last = self.evaluate.last_obs
            next_dispatch = None if last is None else np.asarray(last.actual_dispatch, dtype=np.float64)
        scored = self._score(obs, dn, due, next_dispatch)
        maint, value, rho = float(scored.maint[0]), float(scored.risk[0]), np.asarray(obs.rho, dtype=np.float64)
        quiet = bool(np.isfinite(value) and np.isfinite(maint) and np.all(np.isfinite(rho)))
        quiet = quiet and rho.max(initial=0.0) < s.rho_threshold and value < s.rho_threshold
        if simulated is not None:
            known = maint if np.isfinite(maint) else self.evaluate.stress_test(obs, self.do_nothing)
            simulated = risk.combined(simulated, known)
        elif not quiet:
            simulated = self.evaluate(obs, self.do_nothing, maintenance=maint)
        if simulated is not None or not quiet:
            quiet = not rules.needs_action(obs, simulated, s.rho_threshold)
        schedule = np.asarray(obs.gen_p, dtype=np.float64) - np.asarray(obs.actual_dispatch, dtype=np.float64)
        last, self.schedule = self.schedule, schedule
        move = None if last is None or last.shape != schedule.shape else schedule - last
        now = int(obs.current_step)
        self.history[now] = (schedule, np.asarray(obs.load_p, np.float64), np.asarray(obs.load_q, np.float64))
        self.history.pop(now - OUTLOOK_DAY - 1, None)
        return Step(obs, due, next_dispatch, simulated, float(scored.losses[0]), quiet, move, value)

    # -- a quiet step: reconnect, revert, unwind, lower the losses ---------------------------------------------------
    def quiet_step(self, step: Step) -> SearchResult | None:
        """Reconnect the best line, else unwind a dispatch the schedule is taking to a generator's limit
        (:func:`~submission.redispatch.endangered`; the guard shifts nothing meanwhile), else the guard, else
        (loadings low) the best revert, else unwind redispatch, else (with ``loss_topology_gain``) a topology that
        lowers the losses: each played only below the threshold (the revert threshold for the last three)."""
        obs, s = step.obs, self.settings
        found = self._confirm_all(step, self._reconnections(obs), s.rho_threshold)
        unwind = [Candidate(*u) for u in redispatch.unwind(obs, self.space)] if s.redispatch else []
        endangered = bool(unwind) and redispatch.endangered(obs, self.space, step.schedule_move)
        if found is None and endangered:
            found = self._confirm_all(step, unwind, s.rho_threshold)
        if found is None and s.guard_limit is not None and not endangered:
            found = self._guard(step)
        if found is None and float(np.nanmax(obs.rho)) < s.revert_rho:
            found = self._revert(step)
            if found is None and s.redispatch:
                found = self._confirm_all(step, unwind, s.revert_rho)
            if found is None and s.loss_topology_gain is not None and np.isfinite(step.losses):
                found = self._lower_losses(step)
        elif found is None and s.loss_topology_gain is not None and np.isfinite(step.losses + step.risk):
            found = self._lower_losses(step, ceiling=step.risk)
        return found

    def _guard(self, step: Step) -> SearchResult | None:
        """A generation shift preparing for the attack still to come in this window, or None.

        The *expected excess* of a grid is the sum over connected attack lines of the opponent's odds of taking the
        line (:meth:`~submission.threat.Opponent.odds`) times how far max rho after losing it exceeds the line's
        limit (:meth:`_limits`: ``guard_limit``, lower for a loss no topology absorbs; a loss that splits the grid
        counts :data:`~submission.risk.GAME_OVER_CONTINGENCY`). With ``guard_remedy`` the odds are each row's own
        (the opponent's draw on the row's screened flows: a shift that unloads one line is charged for the draw it
        moves onto the others) and the shifts keep both generators a ramp from their limits
        (:func:`~submission.redispatch.shifts` with ``reserve``). A shift that leaves a dispatch the schedule takes
        to a generator's limit (:func:`~submission.redispatch.endangered`) is no candidate. When do-nothing's excess
        is above 0, every pair shift is screened under the losses of the lines within :data:`GUARD_BAND` of their
        limit or above; one qualifies when it lowers the excess by ``guard_gain`` or more, keeps the grid's own
        screened max rho below ``guard_rho`` and makes no line's loss worse above its limit (the guard never trades
        one likely attack for another). The best, and it combined with the next best disjoint ones, are screened
        again; the lowest excess that still qualifies is confirmed by simulate below ``guard_rho``."""
        s, screen = self.settings, getattr(self.scorer, "screen", None)
        if self.watch is None or screen is None or not self.watch.pending or self.evaluate.exhausted:
            return None
        obs = step.obs
        lines, odds = self.watch.opponent.odds(obs)
        # with guard_remedy, each row is weighed by the odds its own flows give (all connected attack lines count)
        odds_of = (lines, np.ones(lines.size, dtype=bool)) if s.guard_remedy is not None else None
        base = self._contingency_excess(step, [self.do_nothing], lines, odds, odds_of=odds_of)
        if base is None:
            return None
        limits = self._limits(step, lines, base[0][0])
        if limits is None:
            return None
        if not self._excess(base[0], base[3], limits)[0] > 0:
            return None
        watched = base[0][0] > limits - GUARD_BAND
        odds_of = None if odds_of is None else (lines, watched)
        lines, odds, before, limits = lines[watched], odds[watched], base[0][:, watched], limits[watched]
        target = self._excess(before, base[3][:, watched], limits)[0] - s.guard_gain
        ceiling = np.maximum(before[0], limits) + GUARD_TOLERANCE

        def qualifies(scored: tuple[np.ndarray, ...]) -> np.ndarray:
            cont, _, own, _ = scored
            return np.isfinite(own) & (own < s.guard_rho) & np.all(cont <= ceiling, axis=1)

        dn = SearchResult(self.do_nothing, "guard", math.inf, 0)
        held = np.asarray(obs.target_dispatch, dtype=np.float64)
        shifts = list(redispatch.shifts(obs, self.space, dn, reserve=s.guard_remedy is not None))
        if shifts:  # none that leaves a dispatch the schedule takes to a limit
            targets = held + np.stack([np.asarray(a.redispatch, dtype=np.float64) for _, a, _ in shifts])
            bad = redispatch.endangered(obs, self.space, step.schedule_move, targets)
            shifts = [shift for shift, out in zip(shifts, bad, strict=True) if not out]
        single = self._contingency_excess(step, [a for _, a, _ in shifts], lines, odds, limits, odds_of)
        if single is None:
            return None
        ranks = np.where(qualifies(single) & (single[1] <= target), single[1], np.inf)
        if not np.isfinite(ranks).any():
            return None
        best = shifts[int(np.argmin(ranks))]
        options = [(best[0], best[1]), *redispatch.combinations(shifts, ranks)]
        combined = self._contingency_excess(step, [a for _, a in options], lines, odds, limits, odds_of)
        if combined is None:
            return None
        fine = qualifies(combined)
        pick = int(np.argmin(np.where(fine, combined[1], np.inf)))
        if not fine[pick]:
            return None
        return self._confirm_all(step, [Candidate(*options[pick])], s.guard_rho)

    def _limits(self, step: Step, lines: np.ndarray, losses: np.ndarray) -> np.ndarray | None:
        """Per attack line of ``lines``, the max rho after its loss above which the guard counts an excess:
        ``guard_limit``; with ``guard_remedy``, min(``guard_limit``, ``guard_remedy`` + the line's *remedy gain*)
        for each line whose loss (``losses``: do-nothing's max rho after it) is within :data:`GUARD_BAND` of
        ``guard_remedy`` or above. The remedy gain is how far the best of the policy's top-K table topologies,
        played with the loss, lowers max rho below do-nothing's after it (the corrective search's first answer to
        that attack): a loss that no topology absorbs gets a limit near ``guard_remedy``. Gains are kept in the
        watch for :data:`REMEDY_STEPS` steps on the same topology and line status. None: the rows are spent."""
        s, watch, obs = self.settings, self.watch, step.obs
        limits = np.full(lines.size, s.guard_limit, dtype=np.float64)
        if s.guard_remedy is None:
            return limits
        key = np.asarray(obs.topo_vect, dtype=np.int8).tobytes() + np.asarray(obs.line_status, bool).tobytes()
        need = np.flatnonzero(np.isfinite(losses) & (losses > s.guard_remedy - GUARD_BAND))

        def fresh(line: int) -> bool:
            got = watch.gains.get(line)
            return got is not None and got[2] == key and watch.step - got[1] < REMEDY_STEPS

        stale = [j for j in need if not fresh(int(lines[j]))]
        if stale:
            if self._rows_spent():
                return None
            table = self._table_candidates(obs, top_k(self.policy.scores(obs), s.k))
            result = self.scorer.screen.score(
                obs, [c.action for c in table], [c.table_index for c in table], [int(lines[j]) for j in stale],
                next_dispatch=step.next_dispatch, approximate_redispatch=True,
            )  # fmt: skip
            self._count(int(result.n_rows))
            usable = np.asarray(result.supported, dtype=bool) & np.isfinite(result.risk)
            after = np.where(usable[:, None], result.contingency_risk, np.inf).min(axis=0, initial=np.inf)
            for j, remedied in zip(stale, after, strict=True):
                gain = float(losses[j] - remedied) if np.isfinite(remedied) else 0.0
                watch.gains[int(lines[j])] = (max(gain, 0.0), watch.step, key)
        for j in need:
            limits[j] = min(s.guard_limit, s.guard_remedy + watch.gains[int(lines[j])][0])
        return limits

    def _contingency_excess(
        self,
        step: Step,
        actions: list,
        lines: np.ndarray,
        odds: np.ndarray,
        limits: np.ndarray | None = None,
        odds_of: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Per action: (max rho after losing each of ``lines``, the expected excess over ``limits``, its own
        screened max rho, the odds weighing it); None when the screen cannot model this step or the rows are spent.
        Without ``limits`` the excess is that over ``guard_limit``. The odds are ``odds`` for every row; with
        ``odds_of`` (the connected attack lines, the mask of ``lines`` among them), each row's own: the opponent's
        draw on the row's screened flows (:meth:`~submission.threat.Opponent.row_odds`)."""
        if self._rows_spent() or not actions:
            return None
        result = self.scorer.screen.score(
            step.obs, actions, None, [int(x) for x in lines], next_dispatch=step.next_dispatch,
            approximate_redispatch=True,
        )  # fmt: skip
        self._count(int(result.n_rows))
        supported = np.asarray(result.supported, dtype=bool)
        if not supported.any():
            return None
        cont = np.where(np.isinf(result.contingency_risk), risk.GAME_OVER_CONTINGENCY, result.contingency_risk)
        own = np.where(supported, np.asarray(result.risk, dtype=np.float64), np.nan)
        limits = np.full(len(lines), self.settings.guard_limit) if limits is None else limits
        weights = np.tile(odds, (len(actions), 1))
        if odds_of is not None and result.rho is not None:
            modelled = np.isfinite(result.rho).any(axis=1)
            row_odds = self.watch.opponent.row_odds(result.rho, odds_of[0])[:, odds_of[1]]
            weights[modelled] = row_odds[modelled]
        return cont, np.where(supported, self._excess(cont, weights, limits), np.inf), own, weights

    def _excess(self, cont: np.ndarray, odds: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """Per row of ``cont`` (max rho after each loss), the odds-weighted excess over each line's limit
        (``odds``: one vector for every row, or one row each)."""
        over = np.clip(np.nan_to_num(cont, nan=risk.GAME_OVER_CONTINGENCY) - limits[None, :], 0.0, None)
        return (over * odds).sum(axis=1)

    def _revert(self, step: Step) -> SearchResult | None:
        """The best revert to the reference topology; with ``revert_loss_margin``, only among those whose screened
        losses exceed do-nothing's by at most the margin (one the scorer cannot model stays a candidate): a
        topology that also lowered the losses is kept."""
        reverts = [Candidate(label, action) for label, action in rules.reverts(step.obs, self.space)]
        margin, keep = self.settings.revert_loss_margin, None
        if margin is not None and np.isfinite(step.losses):

            def keep(scored: Scored) -> np.ndarray:
                return np.flatnonzero(~(np.isfinite(scored.losses) & (scored.losses > step.losses + margin)))

        return self._confirm_all(step, reverts, self.settings.revert_rho, keep)

    def _lower_losses(self, step: Step, ceiling: float | None = None) -> SearchResult | None:
        """Among the policy's top-K, the table topologies whose screened losses are below do-nothing's by
        ``loss_topology_gain`` MW or more and whose screened risk stays below the revert threshold; the ``confirm``
        lowest-loss of them confirmed, the best played below the revert threshold (the score pays for losses).
        With a ``ceiling`` (a quiet step at or above the revert threshold: do-nothing's screened risk), the reverts
        compete too, and a move must not raise max rho: screened at most the ceiling, simulated below it plus
        :data:`LOSS_TOLERANCE`; and it must hold over the next hours (:meth:`_holds_ahead`)."""
        s, limit = self.settings, step.losses - self.settings.loss_topology_gain
        below = s.revert_rho if ceiling is None else ceiling + LOSS_TOLERANCE

        def keep(scored: Scored) -> np.ndarray:
            value, losses = scored.risk, scored.losses
            ok = np.isfinite(value) & np.isfinite(losses) & (losses <= limit)
            ok = np.flatnonzero(ok & ((value < s.revert_rho) if ceiling is None else (value <= ceiling)))
            ok = ok[np.argsort(losses[ok], kind="stable")][: s.n_confirm]
            return ok if ceiling is None else ok[self._holds_ahead(step, [candidates[i] for i in ok])]

        candidates = self._table_candidates(step.obs, top_k(self.policy.scores(step.obs), s.k))
        if ceiling is not None and self.outlook(step.obs) is None:
            return None
        if ceiling is not None:
            reverts = [Candidate(label, action) for label, action in rules.reverts(step.obs, self.space)]
            candidates = reverts + candidates
        return self._confirm(step, candidates, below, keep=keep).best

    def outlook(self, obs: Any) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
        """The injections (generator schedules, load p, load q) expected :data:`OUTLOOK_STEPS` steps ahead: the
        current ones plus how they moved over the same steps a day (:data:`OUTLOOK_DAY`) before, schedules kept
        within [0, pmax]; None until the agent has seen that day (never the chronics' future)."""
        now, seen = int(obs.current_step), self.history
        if any(now - t not in seen for t in (0, OUTLOOK_DAY)):
            return None
        then = [seen.get(now - OUTLOOK_DAY + ahead) for ahead in OUTLOOK_STEPS]
        if any(t is None for t in then):
            return None
        return [day_ahead(seen[now], seen[now - OUTLOOK_DAY], t, self.space.gen_pmax) for t in then]

    def _holds_ahead(self, step: Step, candidates: list[Candidate]) -> np.ndarray:
        """Per candidate, whether it holds on :meth:`outlook`'s injections: at each step ahead its screened max rho
        at most do-nothing's plus :data:`LOSS_TOLERANCE`, and its screened losses summed over them below
        do-nothing's. False throughout when the screen cannot model the outlook or the rows are spent."""
        screen, outlook = getattr(self.scorer, "screen", None), self.outlook(step.obs)
        holds = np.ones(len(candidates), dtype=bool)
        if not candidates or screen is None or outlook is None:
            return ~holds
        actions = [self.do_nothing] + [c.action for c in candidates]
        index = [None] + [c.table_index for c in candidates]
        losses = np.zeros(len(actions))
        for injections in outlook:
            if self._rows_spent():
                return ~holds
            result = screen.score(step.obs, actions, index, next_dispatch=step.next_dispatch, injections=injections)
            self._count(int(result.n_rows))
            value = np.where(result.supported, result.risk, np.nan)
            if not np.isfinite(value[0]):
                return ~holds
            holds &= np.isfinite(value[1:]) & (value[1:] <= value[0] + LOSS_TOLERANCE)
            losses += np.asarray(result.losses, dtype=np.float64)
        return holds & np.isfinite(losses[1:]) & (losses[1:] < losses[0])

    # -- a step that needs action: the action set, the rest of the table, generation shifts -------------------------
    def risk_step(self, step: Step) -> SearchResult | None:
        """Reconnections and the policy's top-K scored, the best confirmed (rows the scorer cannot model are
        simulated among those); while the best leaves max rho at ``widen_rho`` or above, the rest of the table
        (``widen_rho`` 0: the whole table at once; null: never; rows the scorer cannot model are simulated there
        only when do-nothing ends the game); then generation shifts on top of the best."""
        obs, s, lost = step.obs, self.settings, step.do_nothing is None
        ranking = top_k(self.policy.scores(obs), len(self.table))
        first = self._reconnections(obs) + self._table_candidates(obs, ranking[: s.k])
        n_top, at_once = len(first), s.widen_rho is not None and s.widen_rho <= 0
        if at_once:  # the whole table at once
            first += self._table_candidates(obs, ranking[s.k :])
        found = self._confirm(step, first, step.do_nothing, first_k=n_top).best
        widen = not at_once and s.widen_rho is not None and (found is None or found.risk >= s.widen_rho)
        if widen and s.k < len(ranking) and not self.evaluate.exhausted:  # the rest built only when needed
            rest, baseline = self._table_candidates(obs, ranking[s.k :]), found.risk if found else step.do_nothing
            found = self._confirm(step, rest, baseline, first_k=len(rest) if lost else 0).best or found
        if s.redispatch and (found is None or found.risk >= s.rho_threshold) and not self.evaluate.exhausted:
            base = found or SearchResult(self.do_nothing, "do-nothing", math.inf if lost else step.do_nothing, 0)
            # under a running dispatch the screen ranks shifts approximately (lost: always), ``shift_confirm`` many
            # confirmed when the grid is not lost
            ranked_only = s.shift_confirm is not None and not lost and step.next_dispatch is not None
            approximate = lost or s.shift_confirm is not None
            found = self._shifts(step, base, s.shift_confirm if ranked_only else s.n_confirm, approximate)
        return found

    def _shifts(self, step: Step, base: SearchResult, n_confirm: int, approximate: bool) -> SearchResult | None:
        """Every single shift on top of ``base`` scored, the best ``n_confirm`` and those the scorer cannot model
        confirmed; then the best disjoint shifts combined (two, then three), scored and confirmed. The lowest risk
        wins; a shift only simulation ranked is combined only when it beat ``base``."""
        shifts = list(redispatch.shifts(step.obs, self.space, base))
        candidates = [Candidate(label, action) for label, action, _ in shifts]
        if not candidates or self.evaluate.exhausted:
            return base if math.isfinite(base.risk) else None
        single = self._confirm(step, candidates, base.risk, len(candidates), None, n_confirm, approximate)
        best, scored = single.best or base, single.scored.risk
        confirmed = np.where(single.risks < base.risk, single.risks, np.inf)
        combos = redispatch.combinations(shifts, np.where(np.isfinite(scored), scored, confirmed))
        if combos:
            combined = [Candidate(label, action) for label, action in combos]
            best = self._confirm(step, combined, best.risk, len(combined), approximate=approximate).best or best
        return best if math.isfinite(best.risk) else None

    # -- sources ----------------------------------------------------------------------------------------------------
    def _reconnections(self, obs: Any) -> list[Candidate]:
        lines = rules.reconnections(obs, self.space, self.settings.maintenance_horizon)
        return [Candidate(label, action) for label, action in lines]

    def _table_candidates(self, obs: Any, ranking: np.ndarray) -> list[Candidate]:
        """The table actions of ``ranking`` the rules allow, in that order; a stripped action (disconnected
        elements) is not the table's, so the screen converts it anew."""
        candidates = []
        for index, action in rules.table_rows(obs, self.table, ranking, self.space):
            reuse = index if action is self.table[index] else None
            candidates.append(Candidate(rules.table_label(index), action, reuse, index))
        return candidates

    # -- score, then confirm -----------------------------------------------------------------------------------------
    def _score(
        self,
        obs: Any,
        candidates: list[Candidate],
        due: list[tuple[int, ...]],
        next_dispatch: Any,
        approximate: bool = False,
    ) -> Scored:
        if self._rows_spent():
            return Scored.unknown(len(candidates))
        scored, rows = self.scorer.score(
            obs, candidates, due, next_dispatch=next_dispatch, approximate_redispatch=approximate
        )
        self._count(rows)
        return scored

    def _rows_spent(self) -> bool:
        """The step's screened rows are spent: nothing more is scored, and the step's budget is exhausted."""
        if self.evaluate.budget.rows_left():
            return False
        self.evaluate.exhausted = True
        return True

    def _count(self, rows: int) -> None:
        self.n_screened += rows
        self.step_screened += rows
        self.evaluate.budget.rows += rows

    def _confirm(
        self,
        step: Step,
        candidates: list[Candidate],
        baseline: float | None,
        first_k: int = 0,
        keep: Callable[[Scored], np.ndarray] | None = None,
        n_confirm: int | None = None,
        approximate: bool = False,
    ) -> Confirmed:
        """Score ``candidates``, keep what ``keep`` keeps of them (indices), confirm the best ``n_confirm`` (config
        ``confirm``) and the unmodelled among the first ``first_k`` (:func:`~submission.search.confirm`)."""
        s = self.settings
        if not candidates or self.evaluate.exhausted:
            return Confirmed(None, np.full(len(candidates), math.inf), Scored.unknown(len(candidates)))
        scored = self._score(step.obs, candidates, step.due, step.next_dispatch, approximate)
        if keep is not None:
            kept = keep(scored)
            candidates, scored = [candidates[i] for i in kept], scored.subset(kept)
        n = s.n_confirm if n_confirm is None else n_confirm
        return confirm(step.obs, candidates, scored, self.evaluate, baseline, n, first_k, s.loss_margin)

    def _confirm_all(
        self, step: Step, candidates: list[Candidate], baseline: float, keep: Callable | None = None
    ) -> SearchResult | None:
        """:meth:`_confirm` with every row the scorer cannot model simulated (the rules' few candidates)."""
        return self._confirm(step, candidates, baseline, first_k=len(candidates), keep=keep).best
