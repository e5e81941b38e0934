"""The screen of SAS's search (issue 8, ../shared/DESIGN.md "screen"): one batched power flow for many candidates.

``obs.simulate`` costs 1.5-3 ms a candidate, mostly grid2op bookkeeping. The screen plays what it plays for a whole
batch with lightsim2grid's ``ScenarioSweepCPP`` (one Newton-Raphson solve per row on one symbolic factorisation),
from the observation alone: ``obs.get_simulator()`` gives a ``LightSimBackend``, ``Simulator.set_state`` puts it on
the next step's forecast injections (``obs.get_forecasted_inj()`` plus grid2op's dispatch), each row plays its
candidate on top, lines that maintenance takes out next step are out, and the protections of grid2op's
``Backend.next_grid_state`` trip lines and solve again. It ignores legality (cooldowns): it ranks, simulate judges.
A row it cannot model is unsupported (risk NaN, for simulate); one that diverges, splits the grid or strands a load
or generator alone on a bus is game over (risk inf).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from . import lightsim
from .risk import rows_max_rho
from .sweep import Row, State, Sweeper, initial_voltages

logger = logging.getLogger(__name__)
#: Newton-Raphson tolerance of the sweep's rows (the backend's own when that is looser): a power mismatch of 1e-6
#: p.u. instead of the backend's 1e-8 moved max rho by at most 6e-8, for 0.3 fewer iterations a row (track 2)
TOLERANCE = 1e-6
_warned: set[str] = set()


def _warn_once(why: str) -> None:
    if why not in _warned:
        _warned.add(why)
        logger.warning("screen: %s", why)


@dataclass
class ScreenResult:
    """Per candidate: ``risk`` (max rho; NaN unsupported, inf game over), ``losses`` (MW: generation minus loads),
    ``supported``, ``contingency_risk`` (candidates x contingencies: max rho after also losing that outage's
    lines; inf when it diverges or splits the grid); ``n_rows``: the rows power-flowed (contingencies and
    protection trips too); ``rho``: each modelled candidate's rho per line after the protections (None: no
    candidate was modelled)."""

    risk: np.ndarray
    losses: np.ndarray
    supported: np.ndarray
    contingency_risk: np.ndarray
    n_rows: int = 0
    rho: np.ndarray | None = None

    @classmethod
    def unsupported(cls, n: int, n_contingencies: int) -> ScreenResult:
        return cls(np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, bool), np.full((n, n_contingencies), np.nan))


class Screen:
    """Batched power flows of many candidate actions from one observation (lightsim2grid ScenarioSweep)."""

    def __init__(self, action_space: Any, table_actions: list, ls: SimpleNamespace, parameters: Any) -> None:
        self._ls, self._space, cls = ls, action_space, type(action_space)
        self._ends = (np.asarray(cls.line_or_pos_topo_vect), np.asarray(cls.line_ex_pos_topo_vect))
        self._is_line = np.isin(np.arange(cls.dim_topo), np.concatenate(self._ends))
        self._sub_starts = np.concatenate([[0], np.cumsum(cls.sub_info)[:-1]])  # topo_vect is by substation
        self._sub_id = np.repeat(np.arange(cls.n_sub), cls.sub_info)  # substation of each topo_vect position
        self._sub_of = [slice(a, a + n) for a, n in zip(self._sub_starts, cls.sub_info, strict=True) for _ in range(n)]
        self._two_busbars = int(getattr(cls, "n_busbar_per_sub", 2)) == 2
        if (p := parameters) is None:
            _warn_once("no environment parameters given: overflow protections are not modelled")
        protections = None if p is None or p.NO_OVERFLOW_DISCONNECTION else (
            float(p.SOFT_OVERFLOW_THRESHOLD), float(p.HARD_OVERFLOW_THRESHOLD), int(p.NB_TIMESTEP_OVERFLOW_ALLOWED)
        )  # fmt: skip
        self._flows = Sweeper(ls, cls, protections)
        self._slack_pos = np.zeros(0, dtype=np.int64)
        self._last_bus, self._known = np.ones(cls.dim_topo, dtype=np.int64), np.zeros(cls.dim_topo, dtype=bool)
        self.reset()  # the per-episode memory: simulator, last state seen, reconnection record
        self._table, self._args = [self.convert(a) for a in table_actions], (action_space, table_actions, parameters)
        for i, row in enumerate(self._table):
            if row is not None:
                row.index = i
        zeros = (np.zeros(cls.dim_topo, np.int8), np.zeros(cls.n_line, np.int8))
        self._table_vectors = [  # set_bus and set_status of every table row, stacked once (a None row sets nothing)
            np.stack([zeros[k] if r is None else (r.set_bus, r.set_status)[k] for r in self._table] + [zeros[k]])
            for k in (0, 1)
        ]

    def __reduce__(self) -> tuple:
        """Copied or pickled (an agent holding it may be), the screen is built again: lightsim2grid's objects
        neither pickle nor copy."""
        return (type(self).build, self._args)

    @classmethod
    def build(cls, action_space: Any, table_actions: list, parameters: Any = None) -> Screen | None:
        """The screen of ``action_space``'s grid with ``table_actions`` converted once; None (and one warning that
        says why) when lightsim2grid cannot be imported or used: the search then simulates alone.

        ``parameters``: the environment's grid2op ``Parameters`` (``env.parameters``), whose overflow protections
        ``obs.simulate`` plays; None: protections not modelled (rows read their flows before any trip)."""
        try:
            ls = lightsim.load()
        except Exception as exc:  # ImportError, a binary that does not load, or a name this release moved
            _warn_once(f"lightsim2grid cannot be imported ({exc!r}); candidates are simulated one by one")
            return None
        try:
            return cls(action_space, list(table_actions), ls, parameters)
        except Exception as exc:
            _warn_once(f"lightsim2grid is unusable here ({exc!r}); candidates are simulated one by one")
            return None

    def convert(self, action: Any) -> Row | None:
        """The row of a grid2op action, read as ``lightsim2grid.lightEnv.topo_action_from_grid2op`` reads it (set_bus,
        set_line_status; here also redispatch) through the public action API; None when the action does more than
        the sweep models (change_bus, change_line_status, injections, storage, curtailment, voltages)."""
        try:
            injection, voltage, _, _, redispatching, storage, curtailment = action.get_types()[:7]
            if injection or voltage or storage or curtailment or action.change_bus.any():
                return None
            if action.line_change_status.any():
                return None
            set_bus = np.asarray(action.set_bus, dtype=np.int8)  # int8: the per-state checks read (rows, dim_topo)
            redispatch = np.asarray(action.redispatch, dtype=np.float64) if redispatching else None
            return self._row(set_bus, np.asarray(action.line_set_status, dtype=np.int8), redispatch)
        except Exception as exc:  # a malformed action is an unsupported row, never a crash
            logger.debug("screen: cannot convert %s: %r", action, exc)
            return None

    def reset(self) -> None:
        """A new episode: a new simulator (made from the episode's first observation) and no reconnection record.
        The simulator's lightsim2grid backend keeps solver state from its last power flow; one kept from the
        previous episode made this episode's rows differ within the solver's tolerance (V by 4.5e-12) and, where
        two candidates tie that closely, its decisions: track-1 validation seed 50139, played by one agent twice,
        lasted 493 steps, then 115 (a new agent: 493 each time)."""
        self._sim = None
        self._seen: tuple = (None, -2)  # class and step of the last observation seen
        self._last_state: tuple = (None, None, None)  # (observation, what else the state depends on, the state)
        self._last_bus[:], self._known[:] = 1, False

    def observe(self, obs: Any) -> None:
        """Remember each element's last bus, where grid2op reconnects a line (a record grid2op keeps private). A
        reconnection is screened only when its line was seen connected with no step missed since: call this every
        step (``score`` calls it too) for reconnections to be screened rather than left to simulate."""
        step = int(obs.current_step)
        if self._seen[0] is not type(obs) or step - self._seen[1] not in (0, 1):
            self._known[:] = False
        topo = np.asarray(obs.topo_vect)
        self._last_bus, self._known = np.where(topo > 0, topo, self._last_bus), self._known | (topo > 0)
        self._seen = (type(obs), step)

    def score(
        self,
        obs: Any,
        actions: list,
        table_index: list[int | None] | None = None,
        contingencies: Sequence[int | Sequence[int]] = (),
        next_dispatch: np.ndarray | None = None,
        approximate_redispatch: bool = False,
        injections: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> ScreenResult:
        """Screen ``actions`` from ``obs`` on the next step's forecast injections; never raises for a bad row.

        Args:
            obs: the current observation (its simulator's backend must be a LightSimBackend).
            actions: grid2op actions: topologies, reconnections, reverts, balanced redispatch shifts.
            table_index: per action, its index in the table given to ``build`` (its conversion is reused), or None.
            contingencies: outages, each a line or lines lost together; ``contingency_risk[:, j]`` is the risk after
                also losing ``contingencies[j]``.
            next_dispatch: do-nothing's simulated ``actual_dispatch``: while a dispatch runs it gives the next step's
                generator setpoints, which are grid2op's optimiser's (without it every row is unsupported: the
                screen never simulates, the agent's budget does).
            approximate_redispatch: model a redispatch shift while a dispatch already runs as if grid2op played
                it as asked (its optimiser spreads it over other generators: rho off by 1e-3 to 5e-3); good enough
                to rank shifts that simulate then confirms. Off, such rows are unsupported.
            injections: (generator schedules, load p, load q) to screen on instead of the forecast's (an outlook
                of a later step); a running dispatch is added to the schedules as to the forecast's.
        """
        n = len(actions)
        lines = [(int(c),) if np.ndim(c) == 0 else tuple(int(x) for x in c) for c in contingencies]
        if any(not outage or not all(0 <= x < len(obs.line_status) for x in outage) for outage in lines):
            raise ValueError(f"contingencies {lines} name lines this grid does not have (or none)")
        if table_index is not None and len(table_index) != n:
            raise ValueError(f"{len(table_index)} table indices for {n} actions")
        try:
            state = self._state(obs, next_dispatch, approximate_redispatch, injections) if n else None
            if state is None:
                return ScreenResult.unsupported(n, len(lines))
            self.observe(obs)
            index = [None] * n if table_index is None else table_index
            rows = [self.convert(a) if t is None else self._table[int(t)] for a, t in zip(actions, index, strict=True)]
            return self._run(state, [self._prepare(state, r) for r in rows], lines)
        except Exception as exc:  # the screen only ranks: a failure sends every row to obs.simulate
            logger.warning("screen: cannot screen this observation (%r); every row goes to simulate", exc)
            return ScreenResult.unsupported(n, len(lines))

    def _row(self, set_bus: np.ndarray, status: np.ndarray, redispatch: np.ndarray | None) -> Row:
        touches = (set_bus[self._ends[0]] != 0) | (set_bus[self._ends[1]] != 0) | (status != 0)
        first = int(np.argmax(set_bus != 0)) if set_bus.any() else -1
        topo = self._flows.topo_action(set_bus, status)
        return Row(set_bus, status, redispatch, topo, touches, first, np.flatnonzero(status > 0))

    def _prepare(self, state: State, row: Row | None) -> Row | None:
        """The row as the sweep can play it: a reconnected line's last buses given explicitly (None when unknown);
        a slack generator moved to the other busbar played as the rest of its substation moving (the same grid,
        busbar labels swapped: the sweep refuses to move a slack generator, and rho does not see labels)."""
        if row is None:
            return None
        if row.moves_slack is None:
            row.moves_slack = bool(row.set_bus[self._slack_pos].any())
        if not row.moves_slack and (row.reconnects.size == 0 or state.status[row.reconnects].all()):
            return row  # nothing to fill in or relabel: most table rows
        reconnected = row.reconnects[~state.status[row.reconnects]]
        set_bus, topo = row.set_bus.copy(), state.topo
        for line in reconnected:
            for end in (self._ends[0][line], self._ends[1][line]):
                if set_bus[end] == 0 and not self._known[end]:
                    return None
                set_bus[end] = set_bus[end] or self._last_bus[end]
        for pos in self._slack_pos:
            if self._two_busbars and set_bus[pos] > 0 and topo[pos] > 0 and set_bus[pos] != topo[pos]:
                where = self._sub_of[pos]  # lines going out for maintenance get no bus: the sweep's mask has them
                final = np.where(set_bus[where] != 0, set_bus[where], topo[where])
                set_bus[where] = np.where((final > 0) & ~state.out_pos[where], 3 - final, set_bus[where])
        return row if np.array_equal(set_bus, row.set_bus) else self._row(set_bus, row.set_status, row.redispatch)

    def _state(
        self, obs: Any, next_dispatch: np.ndarray | None, approximate: bool, injections: tuple | None = None
    ) -> State | None:
        """``_new_state``, once per observation: the screens of one step (do-nothing, the action set, the rest of
        the table, shifts) share it (grid2op's ``Simulator.set_state`` copies the observation, ~5 ms on track 2).
        The observation is held, so that its ``id`` cannot come back as another's."""
        dispatch = None if next_dispatch is None else np.asarray(next_dispatch).tobytes()
        outlook = None if injections is None else b"".join(np.asarray(x).tobytes() for x in injections)
        inputs = (int(obs.current_step), dispatch, approximate, outlook)
        held, held_inputs, state = self._last_state
        if held is obs and held_inputs == inputs:
            return state
        state = self._new_state(obs, next_dispatch, approximate, injections)
        self._last_state = (obs, inputs, state)
        return state

    def _new_state(
        self, obs: Any, next_dispatch: np.ndarray | None, approximate: bool, injections: tuple | None = None
    ) -> State | None:
        """The simulator put on the next step's forecast injections (or ``injections``), or None when the screen
        cannot model them."""
        if self._sim is None or type(self._sim.current_obs) is not type(obs):
            self._sim = obs.get_simulator()
        backend = self._sim.backend
        if not isinstance(backend, self._ls.LightSimBackend):
            _warn_once(f"the simulator's backend is a {type(backend).__name__}, not a LightSimBackend")
            return None
        modelled = self._injections(obs, next_dispatch, approximate, injections)
        if modelled is None:
            return None
        gen_set, room, load_p, load_q = modelled
        self._sim.set_state(obs, new_gen_p=gen_set, new_load_p=load_p, new_load_q=load_q)
        if not self._sim.converged:
            return None
        grid = lightsim.grid(backend)  # the LSGrid the sweep runs on, as lightsim2grid's own ScenarioSweep reads it
        if self._slack_pos.size == 0:
            slack = [i for i, g in enumerate(grid.get_generators()) if g.is_slack or g.slack_weight > 0]
            self._slack_pos = np.asarray(type(obs).gen_pos_topo_vect)[slack]
        status = np.asarray(obs.line_status, dtype=bool)
        out = (np.asarray(obs.time_next_maintenance) == 1) & status
        out_pos = np.zeros(self._is_line.size, dtype=bool)
        out_pos[self._ends[0][out]] = out_pos[self._ends[1][out]] = True
        counter = getattr(obs, "timestep_protection_engaged", obs.timestep_overflow)
        v_init = initial_voltages(backend.V, obs.topo_vect, self._sub_id, self._space.n_sub)
        return State(
            grid, (v_init, int(backend.max_it), max(float(backend.tol), TOLERANCE)),
            backend.get_algo_types()[0],
            np.asarray(obs.thermal_limit, dtype=np.float64), np.asarray(obs.topo_vect), status, gen_set, room,
            float(np.sum(load_p)), out, out_pos, np.asarray(counter),
        )  # fmt: skip

    def _injections(
        self, obs: Any, next_dispatch: np.ndarray | None, approximate: bool, injections: tuple | None = None
    ) -> tuple | None:
        """Generator setpoints (forecast, or ``injections``' schedules, plus the next step's actual dispatch), what
        grid2op lets a redispatch move them to (None: not modelled), and the forecast loads (or ``injections``');
        None when the screen cannot model them. Under a target dispatch the actual one is grid2op's optimiser's:
        ``next_dispatch``."""
        gen_p, gen_v, load_p, load_q = obs.get_forecasted_inj()
        if injections is not None:
            gen_p, load_p, load_q = injections
        if not np.allclose(gen_v, obs.gen_v, rtol=1e-5, atol=1e-3):
            _warn_once("a forecast changes generator voltage setpoints, which the screen does not model")
            return None
        dispatch, space = np.asarray(obs.actual_dispatch, dtype=np.float64), self._space
        dispatching = np.any(np.abs(obs.target_dispatch) > 1e-7) or np.any(np.abs(dispatch) > 1e-7)
        if dispatching and next_dispatch is None:
            return None
        if dispatching:
            dispatch = np.asarray(next_dispatch, dtype=np.float64)
        p = np.asarray(obs.gen_p, dtype=np.float64)
        room = (np.maximum(p - space.gen_max_ramp_down, space.gen_pmin) - 1e-6,
                np.minimum(p + space.gen_max_ramp_up, space.gen_pmax) + 1e-6)  # fmt: skip
        exact = not dispatching or approximate
        return np.asarray(gen_p, dtype=np.float64) + dispatch, room if exact else None, load_p, load_q

    def _classify(self, state: State, rows: list[Row | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row: modelled, game over without a power flow; and each row's line status after it.

        Unsupported: no conversion, a slack generator moved that ``_prepare`` could not relabel, a bus set on a
        disconnected line it does not reconnect, a line that maintenance takes out touched, a redispatch grid2op
        would not play as asked. Game over: a bus with loads or generators but no line (the backend diverges)."""
        topo = state.topo.astype(np.int8)
        ok = np.array([r is not None for r in rows], dtype=bool)
        set_bus, set_status = self._stacked(rows)
        status = np.where(set_status != 0, set_status > 0, state.status[None, :]) & ~state.out
        status &= (set_bus[:, self._ends[0]] >= 0) & (set_bus[:, self._ends[1]] >= 0)
        slack = set_bus[:, self._slack_pos]
        ok &= ~np.any((slack != 0) & (slack != topo[self._slack_pos]), axis=1)
        ends_set = (set_bus[:, self._ends[0]] > 0) | (set_bus[:, self._ends[1]] > 0)
        ok &= ~np.any(ends_set & ~status & ~state.out, axis=1) & ~np.any((ends_set | (set_status != 0)) & state.out, 1)
        final = np.where(set_bus != 0, set_bus, topo[None, :])
        for end in self._ends:
            final[:, end] = np.where(status, final[:, end], -1)
        game_over = np.zeros(len(rows), dtype=bool)
        for bus in (1, 2) if self._two_busbars else range(1, int(self._space.n_busbar_per_sub) + 1):
            here = final == bus
            lines = np.add.reduceat(here & self._is_line, self._sub_starts, axis=1, dtype=np.int16)
            others = np.add.reduceat(here & ~self._is_line, self._sub_starts, axis=1, dtype=np.int16)
            game_over |= np.any((others > 0) & (lines == 0), axis=1)
        for i in np.flatnonzero(ok):
            ok[i] = rows[i].redispatch is None or self._redispatch_fits(state, rows[i].redispatch)
        return ok & ~game_over, ok & game_over, status

    def _stacked(self, rows: list[Row | None]) -> tuple[np.ndarray, np.ndarray]:
        """The rows' set_bus and set_status vectors as (rows, positions) and (rows, lines) matrices: table rows
        gathered from the table's stacked vectors, the others (and None: nothing set) copied in."""
        index = np.array([len(self._table) if r is None else r.index for r in rows], dtype=np.int64)
        other = np.flatnonzero(index < 0)
        set_bus, set_status = (m[np.where(index < 0, len(self._table), index)] for m in self._table_vectors)
        for i in other:
            set_bus[i], set_status[i] = rows[i].set_bus, rows[i].set_status
        return set_bus, set_status

    def _redispatch_fits(self, state: State, redispatch: np.ndarray) -> bool:
        """A balanced shift of redispatchable generators within their ramps and limits, with no dispatch running:
        grid2op plays it as asked. Otherwise its optimiser spreads it over other generators (measured: 1e-3 in
        rho), which the screen does not reproduce: unsupported."""
        moved = np.abs(redispatch) > 1e-7
        if state.gen_room is None or abs(float(redispatch.sum())) > 1e-3:
            return False
        low, high, new_p = state.gen_room[0][moved], state.gen_room[1][moved], (state.gen_set + redispatch)[moved]
        return bool(np.all(self._space.gen_redispatchable[moved]) and np.all((new_p >= low) & (new_p <= high)))

    def _run(self, state: State, rows: list[Row | None], lines: list[tuple[int, ...]]) -> ScreenResult:
        """The modelled rows, and each (row, outage) pair whose lines the row keeps one of, in one batch."""
        plan, game_over, status = self._classify(state, rows)
        result = ScreenResult.unsupported(len(rows), len(lines))
        result.risk[game_over] = result.losses[game_over] = np.inf
        result.supported[game_over], result.contingency_risk[game_over] = True, np.inf
        idx = np.flatnonzero(plan)
        if idx.size == 0:
            return result
        # an outage counts for a row that keeps one of its lines at least; the lines the row keeps are lost
        member = np.zeros((len(lines), state.status.size), dtype=bool)
        for j, outage in enumerate(lines):
            member[j, list(outage)] = True
        kept = status[idx].astype(bool)
        pair_k, pair_j = np.nonzero(kept.astype(np.int32) @ member.T.astype(np.int32))
        batch = [rows[i] for i in idx] + [rows[idx[k]] for k in pair_k]
        lost = np.zeros((len(batch), state.status.size), dtype=bool)
        lost[idx.size :] = member[pair_j] & kept[pair_k]
        rho, losses, result.n_rows = self._flows.simulate(state, batch, lost)
        risk = np.where(np.isnan(rho).all(axis=1), np.nan, rows_max_rho(rho))
        result.risk[idx], result.losses[idx], result.supported[idx] = risk[: idx.size], losses[: idx.size], True
        result.supported[idx] &= ~np.isnan(risk[: idx.size])
        contingency = np.repeat(risk[: idx.size, None], len(lines), axis=1)  # lines the row loses anyway
        contingency[pair_k, pair_j] = risk[idx.size :]
        result.contingency_risk[idx] = contingency
        result.rho = np.full((len(rows), rho.shape[1]), np.nan)
        result.rho[idx] = rho[: idx.size]
        return result
