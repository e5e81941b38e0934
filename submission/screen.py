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

logger = logging.getLogger(__name__)
CHUNK = 64  # rows per sweep, see Screen._chunked
#: Newton-Raphson tolerance of the sweep's rows (the backend's own when that is looser): a power mismatch of 1e-6
#: p.u. instead of the backend's 1e-8 moved max rho by at most 6e-8, for 0.3 fewer iterations a row (track 2)
TOLERANCE = 1e-6
_warned: set[str] = set()


def _warn_once(why: str) -> None:
    if why not in _warned:
        _warned.add(why)
        logger.warning("screen: %s", why)


def row_risk(rho: np.ndarray) -> np.ndarray:
    """``search.risk`` of each row of a (rows, lines) rho matrix: max rho; a row with a non-finite rho is inf."""
    rho = np.asarray(rho, dtype=np.float64)
    top = rho.max(axis=-1, initial=-np.inf)
    return np.where(np.all(np.isfinite(rho), axis=-1) & (rho.shape[-1] > 0), top, np.inf)


@dataclass
class ScreenResult:
    """Per candidate: ``risk`` (max rho; NaN unsupported, inf game over), ``losses`` (MW: generation minus loads),
    ``supported``, ``contingency_risk`` (candidates x contingencies: max rho after also losing that line; inf when
    it diverges or splits the grid); ``n_rows``: the rows power-flowed (contingencies and protection trips too)."""

    risk: np.ndarray
    losses: np.ndarray
    supported: np.ndarray
    contingency_risk: np.ndarray
    n_rows: int = 0

    @classmethod
    def unsupported(cls, n: int, n_contingencies: int) -> ScreenResult:
        return cls(np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, bool), np.full((n, n_contingencies), np.nan))


@dataclass
class _Row:
    """A candidate for the sweep: grid2op set_bus / set_line_status vectors, redispatch (MW, or None), their
    lightsim2grid ``TopoAction``, the lines whose status or ends they set, the first position they set."""

    set_bus: np.ndarray
    set_status: np.ndarray
    redispatch: np.ndarray | None
    topo: Any
    touches: np.ndarray
    first: int
    reconnects: np.ndarray  # the lines it sets connected
    moves_slack: bool | None = None  # sets the bus of a slack generator (known once the screen has seen a state)
    index: int = -1  # its row in the table's stacked vectors (Screen._stacked), -1 when not a table row as is


@dataclass
class _State:
    """The observation's next step as the sweep sees it (the Screen keeps the simulator that holds ``grid``)."""

    grid: Any
    solve: tuple  # the backend's initial voltages, max iterations, tolerance
    algo: Any
    thermal: np.ndarray
    topo: np.ndarray
    status: np.ndarray
    gen_set: np.ndarray
    gen_room: tuple | None  # lowest and highest setpoint grid2op allows each generator; None: a dispatch runs
    load_total: float
    out: np.ndarray  # lines that planned maintenance takes out at the next step
    out_pos: np.ndarray  # their ends' topo_vect positions
    counter: np.ndarray  # each line's protection counter (steps above the soft overflow threshold)


class Screen:
    """Batched power flows of many candidate actions from one observation (lightsim2grid ScenarioSweep)."""

    #: model a redispatch shift while a dispatch already runs, as if grid2op played it as asked (its optimiser
    #: spreads it over other generators: rho off by 1e-3 to 5e-3). Good enough to rank shifts that simulate then
    #: confirms; off, such rows are unsupported.
    approximate_redispatch = False

    def __init__(self, action_space: Any, table_actions: list, ls: SimpleNamespace, parameters: Any) -> None:
        self._ls, self._space, cls = ls, action_space, type(action_space)
        self._kinds, self._ids = np.empty(cls.dim_topo, dtype=object), np.zeros(cls.dim_topo, dtype=np.int64)
        for name in ("load", "gen", "line_or", "line_ex", "storage"):
            pos = np.asarray(getattr(cls, f"{name}_pos_topo_vect"), dtype=np.int64)
            self._kinds[pos], self._ids[pos] = getattr(ls.ElementType, name), np.arange(pos.size)
        self._ends = (np.asarray(cls.line_or_pos_topo_vect), np.asarray(cls.line_ex_pos_topo_vect))
        self._is_line = np.isin(np.arange(cls.dim_topo), np.concatenate(self._ends))
        self._sub_starts = np.concatenate([[0], np.cumsum(cls.sub_info)[:-1]])  # topo_vect is by substation
        self._sub_id = np.repeat(np.arange(cls.n_sub), cls.sub_info)  # substation of each topo_vect position
        self._sub_of = [slice(a, a + n) for a, n in zip(self._sub_starts, cls.sub_info, strict=True) for _ in range(n)]
        self._two_busbars = int(getattr(cls, "n_busbar_per_sub", 2)) == 2
        if (p := parameters) is None:
            _warn_once("no environment parameters given: overflow protections are not modelled")
        self._protections = None if p is None or p.NO_OVERFLOW_DISCONNECTION else (
            float(p.SOFT_OVERFLOW_THRESHOLD), float(p.HARD_OVERFLOW_THRESHOLD), int(p.NB_TIMESTEP_OVERFLOW_ALLOWED)
        )  # fmt: skip
        self._do_nothing, self._sim, self._slack_pos = action_space({}), None, np.zeros(0, dtype=np.int64)
        self._last_bus, self._known = np.ones(cls.dim_topo, dtype=np.int64), np.zeros(cls.dim_topo, dtype=bool)
        self._seen: tuple = (None, -2)  # class and step of the last observation seen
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
            from lightsim2grid import LightSimBackend
            from lightsim2grid.lightsim2grid_cpp import ElementType, ScenarioSweepCPP, TopoAction
        except Exception as exc:  # ImportError, or a binary that does not load
            _warn_once(f"lightsim2grid cannot be imported ({exc!r}); candidates are simulated one by one")
            return None
        ls = SimpleNamespace(LightSimBackend=LightSimBackend, ElementType=ElementType, TopoAction=TopoAction)
        ls.Sweep = ScenarioSweepCPP
        try:
            return cls(action_space, list(table_actions), ls, parameters)
        except Exception as exc:
            _warn_once(f"lightsim2grid is unusable here ({exc!r}); candidates are simulated one by one")
            return None

    def convert(self, action: Any) -> _Row | None:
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
        contingencies: Sequence[int] = (),
        next_dispatch: np.ndarray | None = None,
    ) -> ScreenResult:
        """Screen ``actions`` from ``obs`` on the next step's forecast injections; never raises for a bad row.

        Args:
            obs: the current observation (its simulator's backend must be a LightSimBackend).
            actions: grid2op actions: topologies, reconnections, reverts, balanced redispatch shifts.
            table_index: per action, its index in the table given to ``build`` (its conversion is reused), or None.
            contingencies: lines; ``contingency_risk[:, j]`` is the risk after also losing ``contingencies[j]``.
            next_dispatch: do-nothing's simulated ``actual_dispatch`` when the caller has it: under a target
                dispatch it gives the next step's generator setpoints (else the screen simulates do-nothing once).
        """
        n, lines = len(actions), [int(c) for c in contingencies]
        if any(not 0 <= c < len(obs.line_status) for c in lines):
            raise ValueError(f"contingencies {lines} name lines this grid does not have")
        if table_index is not None and len(table_index) != n:
            raise ValueError(f"{len(table_index)} table indices for {n} actions")
        try:
            state = self._state(obs, next_dispatch) if n else None
            if state is None:
                return ScreenResult.unsupported(n, len(lines))
            self.observe(obs)
            index = [None] * n if table_index is None else table_index
            rows = [self.convert(a) if t is None else self._table[int(t)] for a, t in zip(actions, index, strict=True)]
            return self._run(state, [self._prepare(state, r) for r in rows], lines)
        except Exception as exc:  # the screen only ranks: a failure sends every row to obs.simulate
            logger.warning("screen: cannot screen this observation (%r); every row goes to simulate", exc)
            return ScreenResult.unsupported(n, len(lines))

    def _row(self, set_bus: np.ndarray, status: np.ndarray, redispatch: np.ndarray | None) -> _Row:
        touches = (set_bus[self._ends[0]] != 0) | (set_bus[self._ends[1]] != 0) | (status != 0)
        first = int(np.argmax(set_bus != 0)) if set_bus.any() else -1
        topo = self._topo(set_bus, status)
        return _Row(set_bus, status, redispatch, topo, touches, first, np.flatnonzero(status > 0))

    def _topo(self, set_bus: np.ndarray, status: np.ndarray) -> Any:
        topo = self._ls.TopoAction()
        for pos in np.flatnonzero(set_bus):
            topo.add_element(self._kinds[pos], int(self._ids[pos]), int(set_bus[pos]))
        for line in np.flatnonzero(status):
            topo.set_line_status(int(line), int(status[line]))
        return topo

    def _prepare(self, state: _State, row: _Row | None) -> _Row | None:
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

    def _state(self, obs: Any, next_dispatch: np.ndarray | None) -> _State | None:
        """The simulator put on the next step's forecast injections, or None when the screen cannot model them."""
        if self._sim is None or type(self._sim.current_obs) is not type(obs):
            self._sim = obs.get_simulator()
        backend = self._sim.backend
        if not isinstance(backend, self._ls.LightSimBackend):
            _warn_once(f"the simulator's backend is a {type(backend).__name__}, not a LightSimBackend")
            return None
        injections = self._injections(obs, next_dispatch)
        if injections is None:
            return None
        gen_set, room, load_p, load_q = injections
        self._sim.set_state(obs, new_gen_p=gen_set, new_load_p=load_p, new_load_q=load_q)
        if not self._sim.converged:
            return None
        grid = backend._grid  # the LSGrid the sweep runs on, read as lightsim2grid's own ScenarioSweep reads it
        if self._slack_pos.size == 0:
            slack = [i for i, g in enumerate(grid.get_generators()) if g.is_slack or g.slack_weight > 0]
            self._slack_pos = np.asarray(type(obs).gen_pos_topo_vect)[slack]
        status = np.asarray(obs.line_status, dtype=bool)
        out = (np.asarray(obs.time_next_maintenance) == 1) & status
        out_pos = np.zeros(self._is_line.size, dtype=bool)
        out_pos[self._ends[0][out]] = out_pos[self._ends[1][out]] = True
        counter = getattr(obs, "timestep_protection_engaged", obs.timestep_overflow)
        return _State(
            grid, (self._initial_voltages(backend.V, obs), int(backend.max_it), max(float(backend.tol), TOLERANCE)),
            backend.get_algo_types()[0],
            np.asarray(obs.thermal_limit, dtype=np.float64), np.asarray(obs.topo_vect), status, gen_set, room,
            float(np.sum(load_p)), out, out_pos, np.asarray(counter),
        )  # fmt: skip

    def _initial_voltages(self, voltages: Any, obs: Any) -> np.ndarray:
        """The rows' starting voltages: the state's solution, each busbar no element uses starting at the voltage
        of its substation's busbar in use (not at the backend's 1 p.u. guess). A row that splits a substation
        starts the new bus near its solution: measured on track 2, 4.1 -> 3.3 Newton iterations a row, the same
        rho to 3e-10. lightsim2grid numbers buses substation-major per busbar: bus b of substation s is
        ``(b - 1) * n_sub + s``."""
        v, n_sub = np.array(voltages), int(type(obs).n_sub)
        if n_sub == 0 or v.size % n_sub or v.size == n_sub:
            return v
        topo, busbars = np.asarray(obs.topo_vect), v.reshape(-1, n_sub)  # (busbars, substations), a view of v
        if topo.max(initial=0) > busbars.shape[0]:
            return v
        used = np.zeros(busbars.shape, dtype=bool)
        used[topo[topo > 0] - 1, self._sub_id[topo > 0]] = True
        has = used.any(axis=0)
        reference = busbars[np.argmax(used, axis=0), np.arange(n_sub)]
        busbars[:] = np.where(used | ~has, busbars, reference)
        return v

    def _injections(self, obs: Any, next_dispatch: np.ndarray | None) -> tuple | None:
        """Generator setpoints (forecast plus the next step's actual dispatch), what grid2op lets a redispatch move
        them to, and the forecast loads. Under a target dispatch the actual one is grid2op's optimiser's: from
        ``next_dispatch``, or from simulating do-nothing (the current one when that ends the game)."""
        gen_p, gen_v, load_p, load_q = obs.get_forecasted_inj()
        if not np.allclose(gen_v, obs.gen_v, rtol=1e-5, atol=1e-3):
            _warn_once("a forecast changes generator voltage setpoints, which the screen does not model")
            return None
        dispatch, space = np.asarray(obs.actual_dispatch, dtype=np.float64), self._space
        dispatching = np.any(np.abs(obs.target_dispatch) > 1e-7) or np.any(np.abs(dispatch) > 1e-7)
        if dispatching and next_dispatch is not None:
            dispatch = np.asarray(next_dispatch, dtype=np.float64)
        elif dispatching:
            sim_obs, _, done, _ = obs.simulate(self._do_nothing)
            dispatch = dispatch if done else np.asarray(sim_obs.actual_dispatch, dtype=np.float64)
        p = np.asarray(obs.gen_p, dtype=np.float64)
        room = (np.maximum(p - space.gen_max_ramp_down, space.gen_pmin) - 1e-6,
                np.minimum(p + space.gen_max_ramp_up, space.gen_pmax) + 1e-6)  # fmt: skip
        exact = not dispatching or self.approximate_redispatch
        return np.asarray(gen_p, dtype=np.float64) + dispatch, room if exact else None, load_p, load_q

    def _classify(self, state: _State, rows: list[_Row | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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

    def _stacked(self, rows: list[_Row | None]) -> tuple[np.ndarray, np.ndarray]:
        """The rows' set_bus and set_status vectors as (rows, positions) and (rows, lines) matrices: table rows
        gathered from the table's stacked vectors, the others (and None: nothing set) copied in."""
        index = np.array([len(self._table) if r is None else r.index for r in rows], dtype=np.int64)
        other = np.flatnonzero(index < 0)
        set_bus, set_status = (m[np.where(index < 0, len(self._table), index)] for m in self._table_vectors)
        for i in other:
            set_bus[i], set_status[i] = rows[i].set_bus, rows[i].set_status
        return set_bus, set_status

    def _redispatch_fits(self, state: _State, redispatch: np.ndarray) -> bool:
        """A balanced shift of redispatchable generators within their ramps and limits, with no dispatch running:
        grid2op plays it as asked. Otherwise its optimiser spreads it over other generators (measured: 1e-3 in
        rho), which the screen does not reproduce: unsupported."""
        moved = np.abs(redispatch) > 1e-7
        if state.gen_room is None or abs(float(redispatch.sum())) > 1e-3:
            return False
        low, high, new_p = state.gen_room[0][moved], state.gen_room[1][moved], (state.gen_set + redispatch)[moved]
        return bool(np.all(self._space.gen_redispatchable[moved]) and np.all((new_p >= low) & (new_p <= high)))

    def _run(self, state: _State, rows: list[_Row | None], lines: list[int]) -> ScreenResult:
        """The modelled rows, and each (row, contingency) pair whose line the row keeps, in one batch."""
        plan, game_over, status = self._classify(state, rows)
        result = ScreenResult.unsupported(len(rows), len(lines))
        result.risk[game_over] = result.losses[game_over] = np.inf
        result.supported[game_over], result.contingency_risk[game_over] = True, np.inf
        idx = np.flatnonzero(plan)
        if idx.size == 0:
            return result
        pair_k, pair_j = np.nonzero(status[idx][:, lines]) if lines else (np.zeros(0, int), np.zeros(0, int))
        batch = [rows[i] for i in idx] + [rows[idx[k]] for k in pair_k]
        lost = np.zeros((len(batch), state.status.size), dtype=bool)
        lost[idx.size + np.arange(pair_k.size), np.asarray(lines, dtype=int)[pair_j]] = True
        rho, losses, result.n_rows = self._simulate(state, batch, lost)
        risk = np.where(np.isnan(rho).all(axis=1), np.nan, row_risk(rho))
        result.risk[idx], result.losses[idx], result.supported[idx] = risk[: idx.size], losses[: idx.size], True
        result.supported[idx] &= ~np.isnan(risk[: idx.size])
        contingency = np.repeat(risk[: idx.size, None], len(lines), axis=1)  # a line the row loses anyway
        contingency[pair_k, pair_j] = risk[idx.size :]
        result.contingency_risk[idx] = contingency
        return result

    def _simulate(self, state: _State, rows: list[_Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """The rows' power flows, then grid2op's protections (``Backend.next_grid_state``): a line above the hard
        threshold, or whose counter passes the allowed steps above the soft one, trips and its row is solved
        again until nothing trips. Returns rho, losses and the number of rows power-flowed."""
        rho, losses = self._chunked(state, rows, lost)
        n_rows, todo = len(rows), np.arange(len(rows))
        if self._protections is None:
            return rho, losses, n_rows
        soft, hard, allowed = self._protections
        counter, raised = np.tile(state.counter, (len(rows), 1)), np.zeros(rho.shape, dtype=bool)
        for _ in range(rho.shape[1]):
            part = rho[todo]
            over = np.isfinite(part) & (part > soft) & ~raised[todo]  # a counter rises once a step
            counter[todo] += over
            raised[todo] |= over
            trip = np.isfinite(part) & (part > 0) & ((part > hard) | (counter[todo] > allowed))
            todo = todo[trip.any(axis=1)]
            if todo.size == 0:
                break
            lost[todo] |= trip[trip.any(axis=1)]
            rho[todo], losses[todo] = self._chunked(state, [rows[i] for i in todo], lost[todo])
            n_rows += todo.size
        return rho, losses, n_rows

    def _chunked(self, state: _State, rows: list[_Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_solve`` on chunks of ``CHUNK`` rows ordered by where they act: a sweep's Jacobian spans the union of
        its rows' buses, so chunks of similar rows solve faster (measured 1.5-2x on the 500 and 1000-row tables)."""
        order = np.argsort([r.first for r in rows], kind="stable")
        rho, losses = np.empty(lost.shape), np.empty(len(rows))
        for part in np.array_split(order, -(-len(rows) // CHUNK)):
            rho[part], losses[part] = self._solve(state, [rows[i] for i in part], lost[part])
        return rho, losses

    def _solve(self, state: _State, rows: list[_Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_sweep``, halving the batch when the sweep refuses it so that a bad row marks only itself (NaN)."""
        try:
            return self._sweep(state, rows, lost)
        except Exception as exc:
            if len(rows) <= 1:
                logger.debug("screen: the sweep refuses a row: %r", exc)
                return np.full((len(rows), lost.shape[1]), np.nan), np.full(len(rows), np.nan)
        h = len(rows) // 2
        first, second = self._solve(state, rows[:h], lost[:h]), self._solve(state, rows[h:], lost[h:])
        return np.concatenate([first[0], second[0]]), np.concatenate([first[1], second[1]])

    def _sweep(self, state: _State, rows: list[_Row], lost: np.ndarray, flat: bool = False) -> tuple:
        """One ScenarioSweep: rho (rows x lines; inf where a row splits the grid or diverges) and losses (MW).
        ``lost``: lines out on top of each row; one the row itself sets goes out through a new TopoAction (the
        sweep refuses a line in both a row's mask and its action). Rows started from the base state's voltages
        that diverge or need most of the iterations are solved again from a flat start: on stressed states the
        first start can diverge or land on another solution where grid2op's backend (started from a DC power
        flow of the row) converges (measured: rho 17.5 instead of 6.7)."""
        touched = lost & np.stack([r.touches for r in rows]) if lost.any() else lost
        topos = [r.topo for r in rows]
        for i in np.flatnonzero(touched.any(axis=1)):
            set_bus, set_status = rows[i].set_bus.copy(), rows[i].set_status.copy()
            set_bus[self._ends[0][touched[i]]] = set_bus[self._ends[1][touched[i]]] = 0
            set_status[touched[i]] = -1
            topos[i] = self._topo(set_bus, set_status)
        out, n_lines = state.out | (lost & ~touched), len(state.grid.get_lines())  # grid2op lines: lines, trafos
        sweep = self._ls.Sweep(state.grid)
        sweep.change_algorithm(state.algo)
        sweep.compute_gen_results = True
        sweep.set_topo_actions(topos)
        if any(r.redispatch is not None for r in rows):
            shift = [np.zeros_like(state.gen_set) if r.redispatch is None else r.redispatch for r in rows]
            sweep.modify_gen_p(state.gen_set + np.stack(shift))
        if out.any():
            sweep.set_contingency_lines(np.ascontiguousarray(out[:, :n_lines]))
            if out.shape[1] > n_lines:
                sweep.set_contingency_trafos(np.ascontiguousarray(out[:, n_lines:]))
        v_init, max_it, tol = state.solve
        sweep.compute(np.ones_like(v_init) if flat else v_init, max_it, tol)
        converged, iters = np.asarray(sweep.converged_mask(), dtype=bool), np.asarray(sweep.get_row_nb_iter())
        rho = np.where(converged[:, None], sweep.compute_flows() * 1000.0 / state.thermal, np.inf)  # kA -> A
        losses = np.where(converged, sweep.get_gen_results()[..., 0].sum(axis=1) - state.load_total, np.inf)
        again = np.flatnonzero((iters > 0) & (~converged | (iters >= max_it - 2)))  # 0 iterations: a split grid
        if again.size and not flat:
            rho[again], losses[again] = self._sweep(state, [rows[i] for i in again], lost[again], flat=True)
        return rho, losses
