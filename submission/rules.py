"""The safety rules around the search, as every winning L2RPN agent has them.

- act only when the grid needs it (max rho above a threshold, or do-nothing simulated to end the game);
- when it is safe: reconnect a line whose cooldown is over, or bring a substation back to the reference
  topology (every connected element on bus 1) when loadings are low — each only if simulation says it helps;
- respect cooldowns and maintenance: no candidate touches a substation in cooldown, no line under (or about to
  go into) maintenance is reconnected or given a bus (see :func:`leaving_ends`), and lines due for maintenance
  soon are anticipated (see :func:`maintenance_stress`).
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


def due_lines(obs: Any, horizon: int) -> list[tuple[int, ...]]:
    """The outages planned maintenance brings within ``horizon`` steps (none for a horizon of 0): for each step at
    which a connected line's maintenance starts, the connected lines that are then in maintenance together (those
    starting on the same step, and those started earlier whose maintenance still runs). Every candidate is judged
    under each outage too: two lines that leave together are lost together (track 1's august takes 44_45_126 and
    41_48_131 out on the same step)."""
    t = np.asarray(obs.time_next_maintenance)
    length = np.maximum(np.asarray(obs.duration_next_maintenance), 1)
    due = np.flatnonzero((t > 0) & (t <= horizon) & np.asarray(obs.line_status, dtype=bool))
    outages: list[tuple[int, ...]] = []
    for start in sorted({int(t[line]) for line in due}):
        outage = tuple(int(m) for m in due if t[m] <= start < t[m] + length[m])
        if outage not in outages:
            outages.append(outage)
    return outages


def maintenance_stress(action_space: Any, due: list[tuple[int, ...]]) -> tuple[tuple[Any, ...], ...] | None:
    """Per outage of ``due`` (:func:`due_lines`), the ways ``obs.simulate`` can play it: its lines disconnected in
    one action, then (where the rules allow one line status change a step, as track 1's do, and the first is
    illegal) each of its lines alone. None if there are none."""
    stress = []
    for outage in due:
        single = tuple(action_space({"set_line_status": [(line, -1)]}) for line in outage)
        joint = action_space({"set_line_status": [(line, -1) for line in outage]})
        stress.append(single if len(outage) == 1 else (joint, *single))
    return tuple(stress) or None


def reconnections(obs: Any, action_space: Any, maintenance_horizon: int) -> list[tuple[str, Any]]:
    """Reconnection actions for disconnected lines out of cooldown and not (about to be) in maintenance."""
    ready = (~np.asarray(obs.line_status)) & (np.asarray(obs.time_before_cooldown_line) == 0)
    ready &= ~soon_in_maintenance(obs, maintenance_horizon)
    return [
        (f"reconnect:{action_space.name_line[line]}", action_space({"set_line_status": [(int(line), 1)]}))
        for line in np.flatnonzero(ready)
    ]


def leaving_ends(obs: Any) -> np.ndarray:
    """Mask of the topo_vect positions of connected lines' ends that maintenance takes out at the next step.

    grid2op takes such a line out whatever the action sets, but ``obs.simulate`` of an action that gives one of its
    ends a bus keeps the line in service (the bus reconnects it in the forecast): a topology that only holds through
    that line is simulated safe and splits the grid when played (track-1 validation seed 50692, step 683). Bus
    assignments on these ends are stripped, as those of disconnected elements are: what is simulated is what the
    environment plays."""
    cls = type(obs)
    going = (np.asarray(obs.time_next_maintenance) == 1) & np.asarray(obs.line_status, dtype=bool)
    mask = np.zeros(int(cls.dim_topo), dtype=bool)
    mask[np.asarray(cls.line_or_pos_topo_vect)[going]] = mask[np.asarray(cls.line_ex_pos_topo_vect)[going]] = True
    return mask


def reverts(obs: Any, action_space: Any) -> list[tuple[str, Any]]:
    """Per substation out of reference topology and out of cooldown: the action putting it back on bus 1 (its
    disconnected elements and the ends of lines maintenance takes out next step left alone)."""
    live = (np.asarray(obs.topo_vect) > 0) & ~leaving_ends(obs)
    topo = np.where(live, np.asarray(obs.topo_vect), 0)
    cooldown = np.asarray(obs.time_before_cooldown_sub)
    result = []
    for sub, where in enumerate(sub_slices(np.asarray(action_space.sub_info))):
        local = topo[where]
        if cooldown[sub] > 0 or not np.any(local > 1):
            continue
        target = np.where(local > 0, 1, 0).astype(int)  # 0 leaves the elements above alone
        result.append(
            (f"revert:{action_space.name_sub[sub]}", action_space({"set_bus": {"substations_id": [(sub, target)]}}))
        )
    return result


def prefilter(
    obs: Any, sub: int, target: np.ndarray, where: slice, leaving: np.ndarray | None = None
) -> np.ndarray | None:
    """What a bus assignment ``target`` on substation ``sub`` becomes before any simulation: None when the
    substation is in cooldown or nothing would change; else ``target`` with the bus assignments of disconnected
    elements stripped (a bus assignment would reconnect them as a side effect), and those of the ends of lines
    maintenance takes out next step (``leaving``: :func:`leaving_ends`, computed when not given)."""
    if np.asarray(obs.time_before_cooldown_sub)[sub] > 0:
        return None
    leaving = leaving_ends(obs) if leaving is None else leaving
    local = np.asarray(obs.topo_vect)[where]
    connected, set_here = (local > 0) & ~leaving[where], target > 0
    if np.array_equal(np.where(set_here & connected, target, local), local):
        return None
    return np.where(connected, target, 0) if np.any(set_here & ~connected) else target


def table_rows(obs: Any, table: Any, indices: np.ndarray, action_space: Any) -> Iterator[tuple[int, Any]]:
    """``(row, action)`` of the table rows in ``indices`` order, pre-filtered before any simulation (see
    :func:`prefilter`); a row whose set_bus is stripped gets a new action, the others the table's own."""
    leaving = leaving_ends(obs)
    for index in indices:
        index = int(index)
        sub = int(table.sub_ids[index])
        target = table.targets[index]
        kept = prefilter(obs, sub, target, table.sub_slices[sub], leaving)
        if kept is None:
            continue
        action = table[index] if kept is target else action_space({"set_bus": {"substations_id": [(sub, kept)]}})
        yield index, action


def table_label(index: int) -> str:
    """The label of table row ``index`` in the agent's records (``table:<row>``)."""
    return f"table:{index}"


def table_candidates(obs: Any, table: Any, indices: np.ndarray, action_space: Any) -> Iterator[tuple[str, Any]]:
    """``(label, action)`` of :func:`table_rows`, labelled by :func:`table_label`."""
    for index, action in table_rows(obs, table, indices, action_space):
        yield table_label(index), action
