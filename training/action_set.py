"""Build the SAS action-space table (paper section 4.2) by brute-force simulation at critical states.

Play training scenarios (env seeds >= 10000). At every *critical* state — a line above ``--critical-rho``,
do-nothing simulated to end the game, or a line attack that started at the last step — simulate the unitary
topology actions of the substations nearest the most loaded lines first, widening ring by ring until the
per-state budget is spent (substations with very many configurations are sampled). The collector then plays the
best action found, so episodes go on and reach more critical states. Actions are ranked by how often they resolve
a state (risk < 1 and better than do-nothing) and then by their total risk reduction; the best ``--keep`` form the
table.

Every state's results are appended to ``states.jsonl`` and the final ``labels.npz`` holds features and per-action
risks over the table: the imitation labels of ``training/pretrain.py``. Rerunning resumes: finished episodes are
skipped, an unfinished one's lines are dropped and it is played again, and ``--episodes`` may grow; any other
setting must be the one ``build.json`` recorded when the folder was started.

    python -m training.action_set --env l2rpn_neurips_2020_track1 --episodes 8 --keep 500 \\
        --out runs/table_track1 --install submission/models/l2rpn_neurips_2020_track1
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import shlex
import sys
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from submission.features import DEFAULT_ATTRIBUTES, extract
from submission.loader import load_agent
from submission.rules import reconnections
from submission.scorer import Candidate, Scored
from submission.search import Evaluator, confirm, simulated_risk
from submission.threat import Opponent
from training.manifest import command_line
from training.scenarios import check_training_seed, make_env, mixes
from training.table_folder import (
    episode_of,
    finished_episodes,
    install,
    read_build,
    record_build,
    settings_error,
    write_atomic,
    write_labels,
)


@dataclass
class BuildArgs:
    env: str
    """environment name (bundled test env by default) or path"""
    episodes: int
    """episodes to play (per mix for multimix envs); episode i plays scenario i % n_scenarios"""
    seed: int
    """first env seed (>= 10000); episode i uses seed + i"""
    budget: int
    """simulate calls per critical state"""
    sub_cap: int
    """at most this many actions of one substation per state (larger substations are sampled)"""
    critical_rho: float
    """a state is critical when max rho reaches this"""
    max_steps: int
    """stop an episode after this many steps (-1: play it to the end)"""
    collector_model: str | None = None
    """model folder of a SAS agent that plays between critical states (None: greedy brute-force collector)"""


def action_key(action_dict: dict) -> str:
    """Canonical text of an action dict (JSON, sorted keys): the identity of an action across states."""
    return json.dumps(action_dict, sort_keys=True)


def substation_rings(env: Any, start_subs: list[int]) -> list[int]:
    """Substations ordered by graph distance (lines as edges) from ``start_subs``, nearest first."""
    neighbours: dict[int, set[int]] = {s: set() for s in range(env.n_sub)}
    for a, b in zip(env.line_or_to_subid, env.line_ex_to_subid, strict=True):
        neighbours[int(a)].add(int(b))
        neighbours[int(b)].add(int(a))
    order, seen, queue = [], set(start_subs), deque(start_subs)
    while queue:
        sub = queue.popleft()
        order.append(sub)
        for n in sorted(neighbours[sub]):
            if n not in seen:
                seen.add(n)
                queue.append(n)
    return order + [s for s in range(env.n_sub) if s not in seen]


def candidate_actions(env: Any, obs: Any, per_sub: list[list[Any]], args: BuildArgs, rng: np.random.Generator):
    """Unitary topology actions nearest the most loaded lines first, up to the budget."""
    hottest = np.argsort(-obs.rho)[:3]
    start = sorted(
        {int(env.line_or_to_subid[line]) for line in hottest} | {int(env.line_ex_to_subid[line]) for line in hottest}
    )
    chosen: list[Any] = []
    for sub in substation_rings(env, start):
        if obs.time_before_cooldown_sub[sub] > 0 or not per_sub[sub]:
            continue
        acts = per_sub[sub]
        if len(acts) > args.sub_cap:
            acts = [acts[i] for i in rng.choice(len(acts), size=args.sub_cap, replace=False)]
        chosen.extend(acts[: args.budget - len(chosen)])
        if len(chosen) >= args.budget:
            break
    return chosen


def attack_started(info: dict, previous: dict | None) -> bool:
    """Whether the ``env.step`` that returned ``info`` started a line attack (``previous``: the step before's info).

    grid2op re-applies an attack at each step of its duration: ``info["opponent_attack_line"]`` (a bool per line,
    None when the opponent does not act) flags the attacked lines at every one of those steps, and
    ``info["opponent_attack_duration"]`` counts the steps left, down by one a step. An attack goes on when the
    step before attacked the same lines with one step more left; anything else starts one. (The observation's
    ``time_since_last_attack`` would say the same, but grid2op fills it only for envs with alerts.)
    """
    lines = info.get("opponent_attack_line")
    if lines is None or not np.any(lines):
        return False
    before = None if previous is None else previous.get("opponent_attack_line")
    if before is None or not np.array_equal(lines, before):
        return True
    return int(info.get("opponent_attack_duration", 0)) != int(previous.get("opponent_attack_duration", 0)) - 1


def is_critical(obs: Any, dn_risk: float | None, critical_rho: float, just_attacked: bool) -> bool:
    """Critical: do-nothing simulated to end the game, max rho at the threshold, or an attack started this step."""
    return dn_risk is None or float(obs.rho.max()) >= critical_rho or just_attacked


def play_episode(job: tuple[BuildArgs, int, str | None]) -> list[dict]:
    """One collector episode; returns one record per critical state."""
    args, episode, mix = job
    parent = make_env(args.env)  # kept alive: a multimix env closes its mixes when it is collected
    env = mixes(parent)[mix]
    seed = check_training_seed(args.seed + episode)
    rng = np.random.default_rng(seed)
    asp = env.action_space
    per_sub = [asp.get_all_unitary_topologies_set(asp, sub_id=s) for s in range(env.n_sub)]
    env.set_id(episode % len(env.chronics_handler.subpaths))
    env.seed(seed)
    obs = env.reset()
    agent = None
    if args.collector_model:
        agent = load_agent(asp, Path(args.collector_model), parameters=env.parameters, opponent=Opponent.from_env(env))
    records, done, step, info, previous = [], False, 0, {}, None
    do_nothing = asp({})
    while not done and (args.max_steps < 0 or step < args.max_steps):
        dn_risk = simulated_risk(obs, do_nothing)
        action = agent.act(obs, 0.0, False) if agent else greedy_reconnection(obs, asp, args.critical_rho)
        if is_critical(obs, dn_risk, args.critical_rho, attack_started(info, previous)):
            record, best, best_risk = brute_force(env, obs, dn_risk, per_sub, args, rng)
            record.update(episode=episode, mix=mix, seed=seed, step=step, scenario=env.chronics_handler.get_name())
            records.append(record)
            played_risk = simulated_risk(obs, action) if agent else None
            if played_risk is None or best_risk < played_risk:
                action = best
        previous = info
        obs, _, done, info = env.step(action)
        step += 1
    return records


def greedy_reconnection(obs: Any, action_space: Any, critical_rho: float) -> Any:
    """The greedy collector's move outside critical states: the best safe line reconnection, or do-nothing."""
    lines = [Candidate(label, action) for label, action in reconnections(obs, action_space, 0)]
    found = confirm(obs, lines, Scored.unknown(len(lines)), Evaluator(), critical_rho, 0, len(lines)).best
    return found.action if found else action_space({})


def brute_force(env: Any, obs: Any, dn_risk: float | None, per_sub, args: BuildArgs, rng) -> tuple[dict, Any, float]:
    """Simulate the candidate actions at one state; the record, the best action and its risk."""
    results: dict[str, float] = {}
    best_risk, best_action = (math.inf if dn_risk is None else dn_risk), env.action_space({})
    for action in candidate_actions(env, obs, per_sub, args, rng):
        value = simulated_risk(obs, action)
        if value is None:
            continue
        results[action_key(action.as_serializable_dict())] = round(value, 5)
        if value < best_risk:
            best_risk, best_action = value, action
    record = {
        "dn_risk": dn_risk,
        "max_rho": float(obs.rho.max()),
        "features": [round(float(x), 5) for x in extract(obs, DEFAULT_ATTRIBUTES)],
        "results": results,
    }
    return record, best_action, best_risk


def rank_actions(records: list[dict], keep: int) -> list[tuple[str, int, float]]:
    """(key, states resolved, total risk reduction) of the best ``keep`` actions."""
    resolved: dict[str, int] = {}
    gain: dict[str, float] = {}
    for rec in records:
        base = 2.0 if rec["dn_risk"] is None else rec["dn_risk"]
        for key, value in rec["results"].items():
            if value < base:
                gain[key] = gain.get(key, 0.0) + (base - value)
                if value < 1.0:
                    resolved[key] = resolved.get(key, 0) + 1
    ranked = sorted(gain, key=lambda k: (-resolved.get(k, 0), -gain[k], k))
    return [(k, resolved.get(k, 0), round(gain[k], 5)) for k in ranked[:keep]]


# ---------------------------------------------------------------------------------------------------------------
# CLI: collect (resumable), rank, write the table, the labels, and optionally install into a model folder
# ---------------------------------------------------------------------------------------------------------------
def collect(args: BuildArgs, out: Path, workers: int) -> list[dict]:
    """Play the episodes not yet done in ``out``; return every state record of the wanted episodes."""
    states, done_file = out / "states.jsonl", out / "episodes_done.json"
    finished = finished_episodes(out)
    env = make_env(args.env)
    mix_names = list(mixes(env))
    jobs = [(args, e, m) for m in mix_names for e in range(args.episodes) if (e, m) not in finished]
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool, tqdm(total=len(jobs), desc="episodes") as bar:
        for (_, episode, mix), records in zip(jobs, pool.map(play_episode, jobs), strict=True):
            with states.open("a") as f:
                f.writelines(json.dumps(r) + "\n" for r in records)
            finished.add((episode, mix))
            write_atomic(done_file, json.dumps(sorted(finished, key=str)))
            bar.update(1)
    wanted = {(e, m) for m in mix_names for e in range(args.episodes)}
    lines = states.read_text().splitlines() if states.is_file() else []
    return [r for r in map(json.loads, lines) if episode_of(r) in wanted]


def episode_settings(args: BuildArgs) -> dict:
    """The settings that decide an episode's records: all but ``episodes``, which a resumed folder may extend."""
    return {k: v for k, v in asdict(args).items() if k != "episodes"}


def recorded_settings(out: Path) -> dict | None:
    """The settings ``out`` was built with: build.json's, else parsed from its command (folders built before
    build.json held them); None when neither says."""
    build = read_build(out)
    if "settings" in build or build["command"] == "unknown":
        return build.get("settings")
    argv = shlex.split(build["command"])
    flags = next((i for i, a in enumerate(argv) if a.startswith("--")), len(argv))
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # argparse's complaint is not the user's error
            return episode_settings(build_args(parse_args(argv[flags:])))
    except (SystemExit, ValueError):
        return None


def resume_error(out: Path, args: BuildArgs) -> str | None:
    """Why ``out`` cannot be resumed with ``args``; None when it can or holds no states yet."""
    return settings_error(out, episode_settings(args), recorded_settings(out))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--env", required=True, help="dataset: a bundled test env, a downloaded dataset (e.g. *_small) or a folder"
    )
    p.add_argument("--episodes", type=int, default=8, help="collector episodes (per mix on multimix envs)")
    p.add_argument("--seed", type=int, default=10000, help="first env seed, >= 10000; episode i uses seed + i")
    p.add_argument("--budget", type=int, default=1000, help="simulate calls per critical state")
    p.add_argument("--sub-cap", type=int, default=300, help="max actions tried per substation per state (sampled)")
    p.add_argument("--critical-rho", type=float, default=0.95, help="max rho at which a state is critical")
    p.add_argument("--max-steps", type=int, default=-1, help="steps per episode (-1: to the end)")
    p.add_argument("--keep", type=int, default=500, help="table size N (PARL: 500 track 1, 1000 track 2)")
    p.add_argument("--workers", type=int, default=1, help="parallel episode processes")
    p.add_argument("--out", type=Path, required=True, help="work folder: states.jsonl, actions.json, labels.npz")
    p.add_argument("--collector-model", type=Path, help="model folder of a SAS agent to play between critical states")
    p.add_argument("--merge", type=Path, action="append", default=[], help="also rank the states of this work folder")
    p.add_argument("--install", type=Path, help="model folder to install actions.json/config.json/MANIFEST.json")
    p.add_argument("--rho-threshold", type=float, default=0.95, help="config: act when max rho reaches this")
    p.add_argument("--revert-rho", type=float, default=0.8, help="config: revert topology below this max rho")
    return p.parse_args(argv)


def build_args(ns: argparse.Namespace) -> BuildArgs:
    return BuildArgs(
        ns.env,
        ns.episodes,
        check_training_seed(ns.seed),
        ns.budget,
        ns.sub_cap,
        ns.critical_rho,
        ns.max_steps,
        str(ns.collector_model) if ns.collector_model else None,
    )


def main(argv: list[str] | None = None) -> int:
    ns = parse_args(argv)
    try:
        args = build_args(ns)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    error = resume_error(ns.out, args)
    if error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    ns.out.mkdir(parents=True, exist_ok=True)
    record_build(ns.out, 0.0, episode_settings(args))  # the settings, before any state is written
    start = time.time()
    records = collect(args, ns.out, ns.workers)
    for folder in ns.merge:
        records += [json.loads(line) for line in (folder / "states.jsonl").read_text().splitlines()]
    ranked = rank_actions(records, ns.keep)
    if not ranked:
        print("error: no critical state produced an improving action; play more episodes", file=sys.stderr)
        return 1
    env = make_env(ns.env)
    from submission.actions import save_table

    keys = [k for k, _, _ in ranked]
    meta = {"ranking": [{"resolved": r, "gain": g} for _, r, g in ranked], "n_states": len(records)}
    save_table(ns.out / "actions.json", [json.loads(k) for k in keys], env.action_space, meta)
    write_labels(ns.out / "labels.npz", records, keys)
    wall = round(time.time() - start, 1)
    build = record_build(ns.out, wall, episode_settings(args))
    total = build["wall_seconds"]
    print(f"{len(records)} critical states, {len(keys)} actions kept, {wall} s (this call), {total} s in all")
    if ns.install:
        entry = {
            "command": command_line(),
            "wall_seconds": build["wall_seconds"],
            "merged_rounds": [read_build(m) for m in ns.merge],
            "data": {
                **asdict(args),
                "keep": ns.keep,
                "n_states": len(records),
                "merged": [str(m) for m in ns.merge],
                "grid2op": __import__("grid2op").__version__,
            },
            "wall_seconds_last_call": wall,
        }
        thresholds = {
            "rho_threshold": ns.rho_threshold,
            "revert_rho": ns.revert_rho,
            "maintenance_horizon": 12,
        }
        install(ns.install, ns.out, env, ns.env, entry, thresholds)
        print(f"installed into {ns.install}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
