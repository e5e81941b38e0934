"""Corrective redispatch: shift generation on top of the best topology when the topology alone is not enough.

This project's addition to SAS (not in the paper). For every ordered pair of redispatchable generators the
largest shift both ramps and limits allow this step is a candidate on top of the best topology found; the best
disjoint shifts are then combined (one grid2op action may redispatch any number of generators);
``submission/pipeline.py`` scores and confirms them. Target dispatch persists in grid2op, so shifts repeated over
a few steps accumulate; :func:`unwind` walks them back, balanced, when the grid is safe again.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from .search import SearchResult

#: smallest shift worth simulating (MW)
MIN_SHIFT_MW = 0.5
#: at most this many disjoint shifts are combined into one action
MAX_COMBINED = 3
#: a target dispatch beyond this (MW) is walked back by :func:`unwind`
MOVING_MW = 0.1


def room(obs: Any, action_space: Any, reserve: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per generator, how far (MW) it may move up and down this step: its ramp, bounded by its limits; with
    ``reserve``, by its limits less one ramp (the generator can still move a whole ramp either way afterwards)."""
    p = np.asarray(obs.gen_p, dtype=np.float64)
    ramp_up, ramp_down = np.asarray(action_space.gen_max_ramp_up), np.asarray(action_space.gen_max_ramp_down)
    up = np.minimum(ramp_up, np.asarray(action_space.gen_pmax) - p - (ramp_up if reserve else 0.0))
    down = np.minimum(ramp_down, p - np.asarray(action_space.gen_pmin) - (ramp_down if reserve else 0.0))
    return up, down


def shifts(
    obs: Any, action_space: Any, base: SearchResult, reserve: bool = False
) -> Iterator[tuple[str, Any, tuple[int, int]]]:
    """``(label, base action + shift, (up, down))`` for every ordered pair of redispatchable generators (with
    ``reserve``, each shift keeps both generators a ramp from their limits: :func:`room`)."""
    gens = np.flatnonzero(np.asarray(action_space.gen_redispatchable))
    up, down = room(obs, action_space, reserve)
    names = action_space.name_gen
    for g_up in gens:
        for g_down in gens:
            amount = float(min(up[g_up], down[g_down]))
            if g_up == g_down or not amount >= MIN_SHIFT_MW:
                continue
            shift = action_space({"redispatch": [(int(g_up), amount), (int(g_down), -amount)]})
            label = f"{base.label}+shift:{names[g_down]}>{names[g_up]}"
            yield label, base.action + shift, (int(g_up), int(g_down))


def combinations(shifts: list, ranks: np.ndarray) -> list[tuple[str, Any]]:
    """The best-ranked disjoint shifts (no generator in two; lower rank is better, non-finite ranks are left
    out), combined: the best two, then the best three. ``shifts`` are :func:`shifts`'s triples."""
    order = [i for i in np.argsort(ranks, kind="stable") if np.isfinite(ranks[i])]
    used: set[int] = set()
    chosen = []
    for i in order:
        label, action, pair = shifts[int(i)]
        if used & set(pair):
            continue
        used |= set(pair)
        chosen.append((label, action))
        if len(chosen) == MAX_COMBINED:
            break
    result, combined, labels = [], None, []
    for label, action in chosen:
        combined = action if combined is None else combined + action
        labels.append(label if not labels else label.rsplit("+", 1)[1])
        if len(labels) > 1:
            result.append(("+".join(labels), combined))
    return result


def unwind(obs: Any, action_space: Any) -> list[tuple[str, Any]]:
    """Move the target dispatch back towards zero, as far as the ramps allow this step, the raised and the lowered
    generators by the same total (:func:`unwind_change`)."""
    change = unwind_change(np.asarray(obs.target_dispatch, dtype=np.float64), action_space)
    moving = np.flatnonzero(np.abs(change) > 1e-6)
    if moving.size == 0:
        return []
    return [("unwind-redispatch", action_space({"redispatch": [(int(g), float(change[g])) for g in moving]}))]


def unwind_change(target: np.ndarray, action_space: Any) -> np.ndarray:
    """Per generator, the change of the target dispatch ``target`` that walks it back towards zero in a step (all
    zeros: nothing worth a step); ``target`` may be a stack of targets (one row each).

    A balanced change is one grid2op realises within the step, after which its dispatch is settled and its
    optimiser idle. Each generator moved by its own ramp leaves the targets unbalanced: the optimiser then runs
    every step until they are all back, and a schedule step the fleet cannot follow ends the game ("infeasible
    redispatching"; generated track-1 week 2012-09-13, docs/scenarios.md). Targets held on one side only (none of
    this agent's shifts leaves them so) are walked back generator by generator."""
    target = np.asarray(target, dtype=np.float64)
    ramp_up, ramp_down = np.asarray(action_space.gen_max_ramp_up), np.asarray(action_space.gen_max_ramp_down)
    lower = np.where(target > MOVING_MW, np.minimum(target, ramp_down), 0.0)  # held up: lowered back
    raise_ = np.where(target < -MOVING_MW, np.minimum(-target, ramp_up), 0.0)  # held down: raised back
    lowered, raised = lower.sum(axis=-1, keepdims=True), raise_.sum(axis=-1, keepdims=True)
    total = np.minimum(lowered, raised)
    balanced = total > MOVING_MW
    with np.errstate(divide="ignore", invalid="ignore"):
        change = np.where(balanced, raise_ * (total / raised) - lower * (total / lowered), 0.0)
    one_side = np.all(target > -1e-6, axis=-1, keepdims=True) | np.all(target < 1e-6, axis=-1, keepdims=True)
    # both sides, one of them within MOVING_MW of zero: nothing left worth a step
    return np.where(~balanced & one_side, raise_ - lower, change)


def endangered(
    obs: Any, action_space: Any, last_move: np.ndarray | None = None, target: np.ndarray | None = None
) -> bool | np.ndarray:
    """Some generator's held dispatch is about to take it to a limit: its schedule, moving on as fast as the next
    step's forecast or its last step's move (``last_move``, MW) says, brings it within reach of the limit (a ramp,
    or the schedule's move over the steps :func:`unwind` needs to bring the dispatch back) in the direction the
    dispatch pushes it. (Forecasts of the dispatchable units lag their schedule by about a step, in the bundled and
    the generated weeks alike: the last move counts.)
    ``target``: the target dispatch to judge (default: the observation's), or a stack of them (one row each, one
    verdict each: the step's schedule and forecast are read once).

    grid2op does not re-check a settled dispatch against the schedule: a unit held down while its schedule winds to
    zero goes below Pmin, after which every change of the target dispatch is infeasible in simulate and the first
    schedule step the rest of the fleet cannot follow ends the game (generated track-1 week 2012-08-26,
    docs/scenarios.md). Such a dispatch is unwound while it still can be."""
    target = np.asarray(obs.target_dispatch if target is None else target, dtype=np.float64)
    held = np.abs(target) > MOVING_MW
    if not held.any():
        return False if target.ndim == 1 else np.zeros(target.shape[0], dtype=bool)
    scheduled = np.asarray(obs.gen_p, dtype=np.float64) - np.asarray(obs.actual_dispatch, dtype=np.float64)
    try:
        forecast = np.asarray(obs.get_forecasted_inj()[0], dtype=np.float64)
    except Exception:  # noqa: BLE001 -- no forecast (the episode's last step): the schedule stands still
        forecast = scheduled
    ramp_up, ramp_down = np.asarray(action_space.gen_max_ramp_up), np.asarray(action_space.gen_max_ramp_down)
    pmin, pmax = np.asarray(action_space.gen_pmin), np.asarray(action_space.gen_pmax)
    down = target < 0  # held down, towards Pmin; held up, towards Pmax
    rate = np.abs(unwind_change(target, action_space))  # how fast the balanced unwind brings each one back
    back = np.where(rate > 1e-6, np.ceil(np.abs(target) / np.maximum(rate, 1e-6)), 1e3) + 1.0  # steps
    step = forecast - scheduled
    if last_move is not None and np.shape(last_move) == step.shape:
        step = np.where(down, np.minimum(step, last_move), np.maximum(step, last_move))
    move = np.where(down, np.maximum(-step, 0.0), np.maximum(step, 0.0))
    nxt = scheduled + step  # the schedule next step
    margin = np.where(down, nxt + target - pmin, pmax - nxt - target)
    reach = np.maximum(np.where(down, ramp_down, ramp_up), move * back)
    verdict = np.any(held & (margin < reach), axis=-1)
    return bool(verdict) if target.ndim == 1 else verdict
