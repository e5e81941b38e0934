"""The agent under test, wrapped: act() wall times, the agent's own counters and its record of every step.

A SAS agent (``submission/agent.py``) keeps, per episode, ``step_records`` (one dict per act() call: ``step``,
``label``, ``kind``, ``n_simulate``, ``n_screened``, ``risk_before``, ``risk_after``, ``act_ms``,
``budget_spent``) and the counters ``n_simulate``, ``n_screened``, ``n_fallbacks``, ``n_exceptions`` and
``first_traceback``. Any other submission may have none of them: each is read with a default, and the per-step
row then holds only the step and its time.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from grid2op.Agent import BaseAgent

COUNTERS = ("n_simulate", "n_screened", "n_fallbacks", "n_exceptions")


class RecordingAgent(BaseAgent):
    """Forwards to the submission's agent and keeps, per episode, what it did and what it cost.

    The Runner (one process) calls ``reset`` at the start of every episode, in order.
    """

    def __init__(self, agent: Any) -> None:
        super().__init__(agent.action_space)
        self.agent = agent
        self.episodes: list[dict] = []

    def reset(self, obs: Any) -> None:
        self.agent.reset(obs)
        self.episodes.append({"act_seconds": [], "steps": [], "counters": dict.fromkeys(COUNTERS)})
        self.episodes[-1]["first_traceback"] = None

    def seed(self, seed: int) -> Any:
        return self.agent.seed(seed)

    def act(self, observation: Any, reward: float, done: bool = False) -> Any:
        records = getattr(self.agent, "step_records", None)
        before = len(records) if isinstance(records, list) else None
        start = time.perf_counter()
        action = self.agent.act(observation, reward, done)
        seconds = time.perf_counter() - start
        episode = self.episodes[-1]
        episode["act_seconds"].append(seconds)
        row = {"step": len(episode["steps"])}
        if before is not None and len(records) == before + 1 and isinstance(records[-1], dict):
            row |= {str(k): jsonable(v) for k, v in records[-1].items()}
        episode["steps"].append(row | {"wall_ms": seconds * 1000.0})
        for name in COUNTERS:
            value = getattr(self.agent, name, None)
            episode["counters"][name] = None if value is None else int(value)
        traceback = getattr(self.agent, "first_traceback", None)
        episode["first_traceback"] = None if traceback is None else str(traceback)
        return action


def jsonable(value: Any) -> Any:
    """numpy scalars to Python numbers, non-finite floats (a predicted game over) to None (strict JSON has no
    infinity), and anything else JSON cannot hold to its ``str``."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def most(rows: list[dict], key: str) -> int | None:
    """The largest ``key`` over the step records that hold it (None: none does)."""
    values = [int(row[key]) for row in rows if row.get(key) is not None]
    return max(values) if values else None


def episode_stats(episode: dict, highres_calls: int) -> dict:
    """Per-episode figures: simulate calls (the agent's own count, else grid2op's), screen rows, fallbacks,
    exceptions, steps whose budget ran out (simulate calls or act() milliseconds: the search stopped early there,
    and with the time limit a slower machine may score differently), steps the guard shifted generation ahead of
    an attack (these two None when the agent does not say), the most simulate calls and screened rows one step
    spent (None when the agent does not say: what a work budget must allow for the agent to play as here) and act()
    wall-time percentiles."""
    ms = np.asarray(episode["act_seconds"]) * 1000.0
    steps, counters = max(len(ms), 1), episode["counters"]
    spent = [row["budget_spent"] for row in episode["steps"] if "budget_spent" in row]
    n_simulate = highres_calls if counters["n_simulate"] is None else counters["n_simulate"]
    n_screened = counters["n_screened"]
    return {
        "n_simulate": int(n_simulate),
        "simulate_per_step": n_simulate / steps,
        "screened_per_step": None if n_screened is None else n_screened / steps,
        "n_fallbacks": counters["n_fallbacks"],
        "n_exceptions": counters["n_exceptions"],
        "budget_spent_steps": sum(bool(s) for s in spent) if spent else None,
        "guard_steps": sum(row.get("kind") == "guard" for row in episode["steps"]) if episode["steps"] else None,
        "max_simulate_step": most(episode["steps"], "n_simulate"),
        "max_screened_step": most(episode["steps"], "n_screened"),
        "first_traceback": episode["first_traceback"],
        "act_p50_ms": float(np.percentile(ms, 50)) if len(ms) else 0.0,
        "act_p99_ms": float(np.percentile(ms, 99)) if len(ms) else 0.0,
        "act_max_ms": float(np.max(ms)) if len(ms) else 0.0,
    }


def write_steps(path: Path, header: dict, episode: dict) -> None:
    """The agent's record of one episode as JSON: ``header`` keys, ``counters``, ``first_traceback``, and
    ``step_records`` (one object per act() call, one per line so that the file reads and diffs line by line)."""
    head = header | {"counters": episode["counters"], "first_traceback": episode["first_traceback"]}
    fields = [f" {json.dumps(key)}: {json.dumps(value)}" for key, value in head.items()]
    steps = ",\n".join(f"  {json.dumps(row)}" for row in episode["steps"])
    path.write_text("{\n" + ",\n".join([*fields, f' "step_records": [\n{steps}\n ]']) + "\n}\n", encoding="utf-8")
