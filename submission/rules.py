"""The safety rules around the search, as every winning L2RPN agent has them.

- act only when the grid needs it (max rho above a threshold, or do-nothing simulated to end the game);
- when it is safe: reconnect a line whose cooldown is over, or bring a substation back to the reference
  topology (every connected element on bus 1) when loadings are low — each only if simulation says it helps;
- respect cooldowns and maintenance: no candidate touches a substation in cooldown, no line under (or about to
  go into) maintenance is reconnected, and lines due for maintenance soon are anticipated (see ``stress``).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def sub_slices(sub_info: np.ndarray) -> list[slice]:
    """The topo_vect positions of each substation (grid2op orders topo_vect by substation)."""
    ends = np.cumsum(sub_info)
    return [slice(int(e - n), int(e)) for n, e in zip(sub_info, ends, strict=True)]


def needs_action(obs: Any, do_nothing_risk: float | None, rho_threshold: float) -> bool:
    """The grid needs action when a line is loaded above the threshold or do-nothing ends the game."""
    return do_nothing_risk is None or do_nothing_risk >= rho_threshold or float(obs.rho.max()) >= rho_threshold


def soon_in_maintenance(obs: Any, horizon: int) -> np.ndarray:
    """Mask of lines whose planned maintenance starts within ``horizon`` steps or is under way."""
    t = np.asarray(obs.time_next_maintenance)
    return (t >= 0) & (t <= horizon) & ((t > 0) | (np.asarray(obs.duration_next_maintenance) > 0))


def maintenance_stress(obs: Any, action_space: Any, horizon: int) -> Any | None:
    """The disconnection of connected lines due for maintenance in 1..horizon steps, or None if there are none."""
    if horizon <= 0:
        return None
    t = np.asarray(obs.time_next_maintenance)
    lines = np.flatnonzero((t > 0) & (t <= horizon) & np.asarray(obs.line_status))
    if lines.size == 0:
        return None
    return action_space({"set_line_status": [(int(line), -1) for line in lines]})


def reconnections(obs: Any, action_space: Any, maintenance_horizon: int) -> list[tuple[str, Any]]:
    """Reconnection actions for disconnected lines out of cooldown and not (about to be) in maintenance."""
    ready = (~np.asarray(obs.line_status)) & (np.asarray(obs.time_before_cooldown_line) == 0)
    ready &= ~soon_in_maintenance(obs, maintenance_horizon)
    return [
        (f"reconnect:{action_space.name_line[line]}", action_space({"set_line_status": [(int(line), 1)]}))
        for line in np.flatnonzero(ready)
    ]


def reverts(obs: Any, action_space: Any) -> list[tuple[str, Any]]:
    """Per substation out of reference topology and out of cooldown: the action putting it back on bus 1."""
    topo = np.asarray(obs.topo_vect)
    cooldown = np.asarray(obs.time_before_cooldown_sub)
    result = []
    for sub, where in enumerate(sub_slices(np.asarray(action_space.sub_info))):
        local = topo[where]
        if cooldown[sub] > 0 or not np.any(local > 1):
            continue
        target = np.where(local > 0, 1, 0).astype(int)  # 0 leaves disconnected elements alone
        result.append(
            (f"revert:{action_space.name_sub[sub]}", action_space({"set_bus": {"substations_id": [(sub, target)]}}))
        )
    return result


def table_candidates(obs: Any, table: Any, indices: np.ndarray, action_space: Any) -> Iterator[tuple[str, Any]]:
    """Table actions in ``indices`` order, pre-filtered before any simulation.

    Drops actions on a substation in cooldown and actions that would not change the topology; strips the bus
    assignments of elements that are disconnected (a bus assignment would reconnect them as a side effect).
    """
    topo = np.asarray(obs.topo_vect)
    cooldown = np.asarray(obs.time_before_cooldown_sub)
    slices = table.sub_slices
    for index in indices:
        index = int(index)
        sub = int(table.sub_ids[index])
        if cooldown[sub] > 0:
            continue
        target = table.targets[index]
        local = topo[slices[sub]]
        connected = local > 0
        set_here = target > 0
        if np.array_equal(np.where(set_here & connected, target, local), local):
            continue  # nothing would change
        if np.any(set_here & ~connected):
            stripped = np.where(connected, target, 0)
            action = action_space({"set_bus": {"substations_id": [(sub, stripped)]}})
        else:
            action = table[index]
        yield f"table:{index}", action


def redispatch_room(obs: Any, action_space: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per generator, how far (MW) it may move up and down this step: its ramp, bounded by its limits."""
    p = np.asarray(obs.gen_p, dtype=np.float64)
    up = np.minimum(np.asarray(action_space.gen_max_ramp_up), np.asarray(action_space.gen_pmax) - p)
    down = np.minimum(np.asarray(action_space.gen_max_ramp_down), p - np.asarray(action_space.gen_pmin))
    return up, down


def redispatch_shifts(obs: Any, action_space: Any, base: Any) -> Iterator[tuple[tuple[str, Any], tuple[int, int]]]:
    """``base``'s action plus a shift of generation from one redispatchable generator to another.

    For every ordered pair (up, down) of redispatchable generators with room to move, the largest amount both
    ramps and limits allow this step; yields ``((label, action), (up, down))`` with the two generators' indices.
    Target dispatch persists, so shifts repeated over steps accumulate.
    """
    gens = np.flatnonzero(np.asarray(action_space.gen_redispatchable))
    up, down = redispatch_room(obs, action_space)
    names = action_space.name_gen
    for g_up in gens:
        for g_down in gens:
            amount = float(min(up[g_up], down[g_down]))
            if g_up == g_down or amount < 0.5:
                continue
            shift = action_space({"redispatch": [(int(g_up), amount), (int(g_down), -amount)]})
            yield (f"{base.label}+shift:{names[g_down]}>{names[g_up]}", base.action + shift), (int(g_up), int(g_down))


def redispatch_unwind(obs: Any, action_space: Any) -> list[tuple[str, Any]]:
    """Move every generator's target dispatch back towards zero, as far as its ramp allows this step."""
    target = np.asarray(obs.target_dispatch, dtype=np.float64)
    moving = np.flatnonzero(np.abs(target) > 0.1)
    if moving.size == 0:
        return []
    ramp = np.where(target > 0, np.asarray(action_space.gen_max_ramp_down), np.asarray(action_space.gen_max_ramp_up))
    change = -np.sign(target) * np.minimum(np.abs(target), ramp)
    return [("unwind-redispatch", action_space({"redispatch": [(int(g), float(change[g])) for g in moving]}))]


class Islanding:
    """Counts the listed lines (e.g. those an opponent attacks) whose loss alone would split the grid.

    On these grids a split grid is a game over, so a topology in which an attackable line is a bridge loses the
    episode the moment that line is attacked. Read from an observation's ``topo_vect`` and ``line_status``; no
    simulation. Nodes are (substation, bus) pairs; a node counts when a load, generator, storage unit or
    remaining line is connected to it.
    """

    def __init__(self, action_space: Any, line_names: list[str]) -> None:
        names = [str(n) for n in action_space.name_line]
        unknown = [n for n in line_names if n not in names]
        if unknown:
            raise ValueError(f"config 'attack_lines' names lines this grid does not have: {unknown}")
        self.lines = np.array([names.index(n) for n in line_names], dtype=int)
        self.n_sub = len(action_space.sub_info)
        self.line_pos = (np.asarray(action_space.line_or_pos_topo_vect), np.asarray(action_space.line_ex_pos_topo_vect))
        self.line_sub = (np.asarray(action_space.line_or_to_subid), np.asarray(action_space.line_ex_to_subid))
        kinds = ("load", "gen", "storage")
        self.inj_pos = np.concatenate([np.asarray(getattr(action_space, f"{k}_pos_topo_vect"), int) for k in kinds])
        self.inj_sub = np.concatenate([np.asarray(getattr(action_space, f"{k}_to_subid"), int) for k in kinds])

    def _node(self, sub: np.ndarray, bus: np.ndarray) -> np.ndarray:
        return sub + (bus - 1) * self.n_sub

    def count(self, obs: Any) -> int:
        """How many of the listed, connected lines would split the grid if disconnected alone."""
        topo = np.asarray(obs.topo_vect)
        status = np.asarray(obs.line_status, dtype=bool)
        bus_or, bus_ex = topo[self.line_pos[0]], topo[self.line_pos[1]]
        connected = status & (bus_or > 0) & (bus_ex > 0)
        node_or = self._node(self.line_sub[0], np.maximum(bus_or, 1))
        node_ex = self._node(self.line_sub[1], np.maximum(bus_ex, 1))
        inj_bus = topo[self.inj_pos]
        inj_nodes = self._node(self.inj_sub[inj_bus > 0], inj_bus[inj_bus > 0])
        n_nodes = max(2, int(topo.max())) * self.n_sub  # grids may have more than two busbars per substation
        result = 0
        for line in self.lines:
            if not connected[line]:
                continue
            keep = connected.copy()
            keep[line] = False
            rows, cols = node_or[keep], node_ex[keep]
            graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_nodes, n_nodes))
            _, labels = connected_components(graph, directed=False)
            active = np.unique(np.concatenate([inj_nodes, rows, cols]))
            result += int(np.unique(labels[active]).size > 1)
        return result
