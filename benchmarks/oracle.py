"""Could any sequence of actions have saved a lost episode from its attack on? A beam over exact copies of the
environment.

Replays the shipped agent on one episode (as ``benchmarks/attack_pairs.py`` does: the env seeded as grid2op's
Runner seeds it, no act time limit) up to the first step of the last attack before the episode's end (or
``--step``), then searches forward in copies of the environment itself (``env.copy()``: its chronics, opponent
and protections; the true future, which no agent has). Each state's children are do-nothing, the agent's own
choice, the ``--tables`` best table rows the rules allow and the ``--shifts`` best single generation shifts on
do-nothing (both ranked by the screen), each stepped in its copy. States are ranked by the overloads weighted by
their counters, sum over lines of (rho - 1)+ * (1 + overflow counter), then max rho; one state is kept per
topology, line status and 5 MW of target dispatch, ``--beam`` of them. ``--beam 1`` is the greedy player with
exact one-step judgements. The horizon is the attack's duration and 24 steps more (``--horizon`` steps).

The agent proposes in every branch from one internal state (its watch and schedule follow the last branch asked);
its choice is a candidate like any other, and every path the search reports is a real sequence of the
environment's steps. docs/lookahead.md ("Shifts after an attack") has the figures.

    python benchmarks/oracle.py --seed 50807 --scenario 1 --beam 30          # a validation seed (>= 10000)
    python benchmarks/oracle.py --seed 7 --scenario 1 --step 18 --horizon 30 --path
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.attack_pairs import attacks, replay, scenario_id, screening_agent  # noqa: E402
from submission import redispatch  # noqa: E402
from submission.pipeline import next_dispatch  # noqa: E402
from submission.policy import top_k  # noqa: E402
from submission.rules import table_label, table_rows  # noqa: E402
from submission.search import SearchResult  # noqa: E402

#: target dispatch is rounded to this (MW) when telling states apart
DISPATCH_GRAIN = 5.0
#: steps searched past the attack's end by default
AFTER_ATTACK = 24


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset (default: %(default)s)")
    p.add_argument("--submission", default=str(ROOT / "submission"), help="submission folder (default: the repo's)")
    p.add_argument("--seed", type=int, required=True, help="env and agent seed of the episode")
    p.add_argument("--scenario", required=True, help="time series id or name (evaluate.py: episode index mod 2)")
    p.add_argument("--step", type=int, help="search from this step (default: the last attack's first step)")
    p.add_argument("--horizon", type=int, help="steps searched (default: the attack's duration + 24)")
    p.add_argument("--beam", type=int, default=1, help="states kept a step (default: %(default)s, greedy)")
    p.add_argument("--tables", type=int, default=12, help="best table rows per state (default: %(default)s)")
    p.add_argument("--shifts", type=int, default=6, help="best single shifts per state (default: %(default)s)")
    p.add_argument("--path", action="store_true", help="print the best state's actions, one a step")
    args = p.parse_args(argv)
    if args.beam < 1 or args.tables < 0 or args.shifts < 0 or (args.horizon is not None and args.horizon < 1):
        p.error("--beam and --horizon must be >= 1, --tables and --shifts >= 0")
    return args


@dataclass
class State:
    """One state of the search: its environment copy, observation, rank and the actions that led to it."""

    env: Any
    obs: Any
    rank: tuple[float, float]
    path: list[tuple[str, Any]]

    def key(self) -> bytes:
        o = self.obs
        dispatch = np.round(np.asarray(o.target_dispatch) / DISPATCH_GRAIN).astype(np.int64)
        return np.asarray(o.topo_vect).tobytes() + np.asarray(o.line_status).tobytes() + dispatch.tobytes()


def rank(obs: Any) -> tuple[float, float]:
    """The overloads weighted by how long each has lasted, then max rho (lower is better)."""
    rho = np.asarray(obs.rho, dtype=np.float64)
    over = np.clip(rho - 1.0, 0.0, None) * (1.0 + np.asarray(obs.timestep_overflow))
    return float(over.sum()), float(rho.max())


def lowest(risk: Any, n: int) -> np.ndarray:
    """Indices of the ``n`` lowest screened risks, best first (unmodelled rows last, ties in row order)."""
    risk = np.asarray(risk, dtype=np.float64)
    return top_k(-np.where(np.isfinite(risk), risk, np.inf), n)


def children(agent: Any, env: Any, obs: Any, tables: int, shifts: int) -> list[tuple[str, Any]]:
    """Do-nothing, the agent's choice, the best table rows and the best single shifts on do-nothing at ``obs``."""
    do_nothing = env.action_space({})
    found: list[tuple[str, Any]] = [("do-nothing", do_nothing)]
    action = agent.act(obs, 0.0, False)  # never raises: a failure is the agent's own fallback
    found.append((f"agent:{agent.step_records[-1]['label']}", action))
    rows = list(table_rows(obs, agent.table, np.arange(len(agent.table)), env.action_space))
    if rows and tables:
        best = lowest(agent.screen.score(obs, [a for _, a in rows]).risk, tables)
        found += [(table_label(rows[i][0]), rows[i][1]) for i in best]
    moves = list(redispatch.shifts(obs, env.action_space, SearchResult(do_nothing, "do-nothing", np.inf, 0)))
    if moves and shifts:
        scored = agent.screen.score(
            obs, [a for _, a, _ in moves], next_dispatch=next_dispatch(obs, do_nothing), approximate_redispatch=True
        )
        found += [(moves[i][0], moves[i][1]) for i in lowest(scored.risk, shifts)]
    return found


def search(
    agent: Any, env: Any, obs: Any, horizon: int, beam: int, tables: int, shifts: int
) -> tuple[int, list, tuple[float, float]]:
    """(steps survived of ``horizon``, the best state's path, its rank) from ``obs`` of ``env`` (left as it
    is): the path is (label, action) a step."""
    states = [State(env.copy(), obs, rank(obs), [])]
    for depth in range(horizon):
        grown = []
        for state in states:
            for label, action in children(agent, state.env, state.obs, tables, shifts):
                copy = state.env.copy()
                after, _, done, _ = copy.step(action)
                if done:
                    copy.close()
                    continue
                grown.append(State(copy, after, rank(after), [*state.path, (label, action)]))
            state.env.close()
        grown.sort(key=lambda s: s.rank)
        kept, seen = [], set()
        for state in grown:
            key = state.key() if len(kept) < beam else None
            if key is not None and key not in seen:
                seen.add(key)
                kept.append(state)
            else:
                state.env.close()
        if not kept:
            return depth, states[0].path, states[0].rank
        states = kept
    for state in states:
        state.env.close()
    return horizon, states[0].path, states[0].rank


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    env, agent = screening_agent(args.env, args.submission, [args.seed])
    scenario = scenario_id(args.scenario)
    end, found = attacks(env, agent, args.seed, scenario)
    start, line = args.step, "-"
    if start is None:
        if not found:
            raise SystemExit(f"seed {args.seed}: no attack in the agent's episode (it ends at step {end})")
        start, line = found[-1]
    duration = int(getattr(env, "_opponent_attack_duration", 0) or 0)
    horizon = args.horizon or duration + AFTER_ATTACK
    horizon = min(horizon, int(env.max_episode_duration()) - start)
    if horizon < 1:
        raise SystemExit(f"--step {start}: the episode has no step left to search after it")
    obs = replay(env, agent, args.seed, scenario, start)
    began = time.perf_counter()
    survived, path, _ = search(agent, env, obs, horizon, args.beam, args.tables, args.shifts)
    verdict = f"survives to step {start + horizon}" if survived == horizon else f"ends at step {start + survived + 1}"
    print(f"seed {args.seed}: attack {line} at step {start}, the agent ends at step {end}; beam {args.beam} "
          f"{verdict} ({time.perf_counter() - began:.0f} s)")  # fmt: skip
    if args.path:
        for i, (label, _) in enumerate(path):
            print(f"  {start + i}: {label}")


if __name__ == "__main__":
    main()
