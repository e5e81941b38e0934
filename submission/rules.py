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


def sub_slices(sub_info: np.ndarray) -> list[slice]:
    """The topo_vect positions of each substation (grid2op orders topo_vect by substation)."""
    ends = np.cumsum(sub_info)
    return [slice(int(e - n), int(e)) for n, e in zip(sub_info, ends, strict=True)]


def needs_action(obs: Any, do_nothing_risk: float | None, rho_threshold: float) -> bool:
    """The grid needs action when a line is loaded above the threshold or do-nothing ends the game.

    An observation whose loadings are not all finite cannot be trusted to be safe: it needs action too.
    """
    rho = np.asarray(obs.rho, dtype=np.float64)
    if do_nothing_risk is None or do_nothing_risk >= rho_threshold or not np.all(np.isfinite(rho)):
        return True
    return rho.size > 0 and float(rho.max()) >= rho_threshold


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
