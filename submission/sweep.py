"""The screen's power flows (``submission/screen.py`` prepares the rows): one lightsim2grid ``ScenarioSweepCPP``
per chunk of similar rows, a flat start for the rows that need one, then grid2op's overflow protections, solved
again until nothing trips."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)
CHUNK = 64  # rows per sweep, see Sweeper._chunked


@dataclass
class Row:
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
    index: int = -1  # its row in the table's stacked vectors (screen.Screen._stacked), -1 when not a table row as is


@dataclass
class State:
    """The observation's next step as the sweep sees it (the screen keeps the simulator that holds ``grid``)."""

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


def initial_voltages(voltages: Any, topo_vect: np.ndarray, sub_id: np.ndarray, n_sub: int) -> np.ndarray:
    """The rows' starting voltages: the state's solution (``voltages``, by lightsim2grid bus), each busbar no
    element uses starting at the voltage of its substation's busbar in use (not at the backend's 1 p.u. guess). A
    row that splits a substation starts the new bus near its solution: measured on track 2, 4.1 -> 3.3 Newton
    iterations a row, the same rho to 3e-10. lightsim2grid numbers buses substation-major per busbar: bus b of
    substation s is ``(b - 1) * n_sub + s``. ``sub_id``: the substation of each topo_vect position."""
    v, n_sub = np.array(voltages), int(n_sub)
    if n_sub == 0 or v.size % n_sub or v.size == n_sub:
        return v
    topo, busbars = np.asarray(topo_vect), v.reshape(-1, n_sub)  # (busbars, substations), a view of v
    if topo.max(initial=0) > busbars.shape[0]:
        return v
    used = np.zeros(busbars.shape, dtype=bool)
    used[topo[topo > 0] - 1, sub_id[topo > 0]] = True
    has = used.any(axis=0)
    reference = busbars[np.argmax(used, axis=0), np.arange(n_sub)]
    busbars[:] = np.where(used | ~has, busbars, reference)
    return v


class Sweeper:
    """Batched power flows of prepared rows on a ``State``: topologies, lines out, redispatch, protections."""

    def __init__(self, ls: SimpleNamespace, cls: Any, protections: tuple | None) -> None:
        """
        Args:
            ls: lightsim2grid's ``Sweep`` (ScenarioSweepCPP), ``TopoAction`` and ``ElementType``.
            cls: the grid2op class of the grid (topo_vect layout).
            protections: grid2op's (soft threshold, hard threshold, steps allowed above the soft one); None: none.
        """
        self._ls, self._protections = ls, protections
        kinds, ids = np.empty(cls.dim_topo, dtype=object), np.zeros(cls.dim_topo, dtype=np.int64)
        for name in ("load", "gen", "line_or", "line_ex", "storage"):
            pos = np.asarray(getattr(cls, f"{name}_pos_topo_vect"), dtype=np.int64)
            kinds[pos], ids[pos] = getattr(ls.ElementType, name), np.arange(pos.size)
        #: per topo_vect position, (lightsim2grid element type, its id) as Python objects for TopoAction.add_element
        self._elements = list(zip(kinds.tolist(), ids.tolist(), strict=True))
        self._ends = (np.asarray(cls.line_or_pos_topo_vect), np.asarray(cls.line_ex_pos_topo_vect))

    def topo_action(self, set_bus: np.ndarray, status: np.ndarray) -> Any:
        """The lightsim2grid ``TopoAction`` of grid2op set_bus / set_line_status vectors."""
        topo, elements, buses = self._ls.TopoAction(), self._elements, set_bus.tolist()
        for pos in np.flatnonzero(set_bus).tolist():  # Python ints: 4.7 µs a track-1 table row against 6.1
            topo.add_element(*elements[pos], buses[pos])
        for line in np.flatnonzero(status).tolist():
            topo.set_line_status(line, int(status[line]))
        return topo

    def simulate(self, state: State, rows: list[Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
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

    def _chunked(self, state: State, rows: list[Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_solve`` on chunks of ``CHUNK`` rows ordered by where they act: a sweep's Jacobian spans the union of
        its rows' buses, so chunks of similar rows solve faster (measured 1.5-2x on the 500 and 1000-row tables)."""
        order = np.argsort([r.first for r in rows], kind="stable")
        rho, losses = np.empty(lost.shape), np.empty(len(rows))
        for part in np.array_split(order, -(-len(rows) // CHUNK)):
            rho[part], losses[part] = self._solve(state, [rows[i] for i in part], lost[part])
        return rho, losses

    def _solve(self, state: State, rows: list[Row], lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    def _sweep(self, state: State, rows: list[Row], lost: np.ndarray, flat: bool = False) -> tuple:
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
            topos[i] = self.topo_action(set_bus, set_status)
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
