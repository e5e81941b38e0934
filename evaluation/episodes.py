"""Read one saved episode back (``EpisodeData.from_disk``) into what its timeline shows, and why it ended.

Steps are grid2op's: step ``t`` applies the agent's ``t``-th action (chosen on observation ``t - 1``, i.e. the
record with ``"step": t - 1``) and the opponent's attack, and yields observation ``t``; the game over of an
episode that lasted ``T`` steps happens at step ``T``. What the logs say about the last step: the Runner keeps
``info["disc_lines"]`` as booleans, so the lines that started the final cascade (level 0, stored as False) are
known exactly, later levels are not, and the power-flow exception is not kept at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from grid2op.Episode import EpisodeData

RECENT = 12  # overflow trips this many steps before the game over are part of its cause


@dataclass
class GameOver:
    """The game over: its step, the lines that tripped in it, and why, clause by clause."""

    step: int
    tripped: list[str]
    clauses: list[str]

    @property
    def cause(self) -> str:
        return "; ".join(self.clauses)


@dataclass
class Timeline:
    """One episode, step by step (index = step; ``max_rho[0]`` is the initial observation)."""

    scenario: str
    steps: int
    total_steps: int
    max_rho: np.ndarray
    n_overloaded: np.ndarray
    n_disconnected: np.ndarray
    actions: list[tuple[int, str, str]] = field(default_factory=list)  # (step, kind, label)
    attacks: list[tuple[int, int, str]] = field(default_factory=list)  # (first step, last step, line)
    maintenance: list[tuple[int, int, str]] = field(default_factory=list)  # (first step, last step, line)
    trips: list[tuple[int, str]] = field(default_factory=list)  # overflow disconnections (step, line)
    game_over: GameOver | None = None


def only_episode(agent_path: Path) -> str:
    """The name of the one episode folder under an agent folder of the logs."""
    names = [p.name for p in Path(agent_path).iterdir() if p.is_dir()]
    if len(names) != 1:
        raise ValueError(f"{agent_path} holds {len(names)} episodes, expected 1: {names}")
    return names[0]


def read_timeline(agent_path: Path, records: list[dict] | None = None) -> Timeline:
    """The timeline of the episode under ``agent_path``; the agent's kinds and labels come from ``records``
    (its per-step record) when given, else every logged action that is not do-nothing counts as "action"."""
    name = only_episode(agent_path)
    ep = EpisodeData.from_disk(str(agent_path), name)
    steps = int(ep.meta["nb_timestep_played"])
    obs = [ep.observations[t] for t in range(min(steps + 1, len(ep.observations)))]
    lost = len(obs) <= steps or not obs[steps].line_status.any()  # grid2op's game-over observation: all off
    valid = obs[:steps] if lost else obs  # the observation after a game over holds nothing
    lines = np.asarray(ep.observations.helper.name_line).astype(str)
    status = np.array([o.line_status for o in valid])
    in_maintenance = np.array([o.time_next_maintenance == 0 for o in valid])
    attacked, by_agent = line_hits(ep.attacks, steps), line_hits(ep.actions, steps)
    timeline = Timeline(
        scenario=name,
        steps=steps,
        total_steps=int(ep.meta["chronics_max_timestep"]),
        max_rho=np.array([float(o.rho.max()) for o in valid]),
        n_overloaded=np.array([int((o.rho >= 1.0).sum()) for o in valid]),
        n_disconnected=(~status).sum(axis=1),
        actions=agent_actions(ep, steps, records),
        attacks=runs(attacked, lines, offset=1),
        maintenance=runs(in_maintenance, lines, offset=0),
    )
    level0 = ~np.asarray(ep.disc_lines[:steps], dtype=bool)  # True: the line started a cascade at that step
    for t in range(1, len(valid)):
        dropped = status[t - 1] & ~status[t] & ~attacked[t - 1] & ~in_maintenance[t] & ~by_agent[t - 1]
        timeline.trips += [(t, str(lines[i])) for i in np.flatnonzero(dropped | level0[t - 1])]
    if lost and steps:
        last = valid[-1]
        tripped = [int(i) for i in np.flatnonzero(level0[steps - 1])]
        timeline.trips += [(steps, str(lines[i])) for i in tripped]
        decided = records[steps - 1] if records and len(records) >= steps else None
        timeline.game_over = game_over(timeline, last, lines, tripped, attacked[steps - 1], decided)
    return timeline


def line_hits(actions: object, steps: int) -> np.ndarray:
    """(steps, n_line) booleans: the action of each step disconnects the line (status or bus), as far as the
    action class allows it at all (``authorized_keys``)."""
    hits = []
    for t in range(steps):
        act, keys = actions[t], actions[t].authorized_keys
        hit = np.zeros(act.n_line, dtype=bool)
        if "set_line_status" in keys:
            hit |= act.line_set_status < 0
        if "change_line_status" in keys:
            hit |= act.line_change_status
        if "set_bus" in keys:
            hit |= (act.line_or_set_bus < 0) | (act.line_ex_set_bus < 0)
        hits.append(hit)
    return np.array(hits, dtype=bool).reshape(steps, -1)


def runs(flags: np.ndarray, lines: np.ndarray, offset: int) -> list[tuple[int, int, str]]:
    """(first step, last step, line) of every run of True per line; ``offset`` turns indices into steps."""
    found = []
    for i in range(flags.shape[1] if flags.ndim == 2 else 0):
        column = np.concatenate([[False], flags[:, i], [False]]).astype(int)
        starts, ends = np.flatnonzero(np.diff(column) == 1), np.flatnonzero(np.diff(column) == -1)
        found += [(int(s) + offset, int(e) - 1 + offset, str(lines[i])) for s, e in zip(starts, ends, strict=True)]
    return sorted(found)


def agent_actions(ep: EpisodeData, steps: int, records: list[dict] | None) -> list[tuple[int, str, str]]:
    """(step, kind, label) of every step where the agent did something other than nothing."""
    if records:
        return [
            (int(r["step"]) + 1, str(r.get("kind")), str(r.get("label")))
            for r in records
            if r.get("kind") not in (None, "do-nothing")
        ]
    acted = []
    for t in range(steps):
        described = ep.actions[t].as_dict()
        if described:
            acted.append((t + 1, "action", ",".join(sorted(described))))
    return acted


def game_over(
    timeline: Timeline, last: object, lines: np.ndarray, tripped: list[int], attack: np.ndarray, decided: dict | None
) -> GameOver:
    """Why the episode ended, clause by clause, from the last observation and the last step's logs; ``decided``
    is the agent's record of its last act() call, when it keeps one."""
    step = timeline.steps
    if tripped:
        detail = ", ".join(
            f"{lines[i]} (rho {last.rho[i]:.3f}, {int(last.timestep_overflow[i])} steps over)" for i in tripped
        )
        clauses = [f"game over at step {step}: {len(tripped)} line(s) tripped by overflow: {detail}"]
    else:
        clauses = [
            f"game over at step {step}: no line tripped by overflow in the last step; the power flow failed "
            "after that step's action (grid2op's logs do not keep the exception)"
        ]
    if attack.any():
        clauses.append(f"under attack: {', '.join(lines[attack])}")
    earlier = [f"{line} at step {t}" for t, line in timeline.trips if step - RECENT <= t < step]
    if earlier:
        clauses.append(f"earlier overflow trips: {', '.join(earlier)}")
    acted = [f"{label} at step {t}" for t, _, label in timeline.actions if step - 3 <= t <= step]
    clauses.append(f"last actions: {', '.join(acted)}" if acted else "no action in the last 3 steps")
    if decided is not None and "label" in decided:
        risk = decided.get("risk_after")
        predicted = "no finite predicted max rho" if risk is None else f"predicted max rho {risk:.3f}"
        clauses.append(
            f"the agent's last decision (step {step}): {decided['label']} after "
            f"{decided.get('n_simulate', '?')} simulate calls, {predicted}"
        )
    return GameOver(step=step, tripped=[str(lines[i]) for i in tripped], clauses=clauses)
