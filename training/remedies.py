"""Remedies for the opponent's attacks that the table lacks, found in the whole topology space.

The table builder (``training/action_set.py``) tries at most ``--sub-cap`` topologies of a substation per state,
sampled; track 1's substation 16 (bus 48, 17 elements) has 65,505 of the grid's 66,810 unitary topologies, and
the shipped table holds none of them. Yet after the attack on 44_45_126 that ends the februaries shorter than
do-nothing, one of them (the load and the lines to 44, 46 and 49 on one bus, the four units and the lines to 47,
50, 53, 65 and 68 on the other) takes max rho from 1.23 to 0.94 where the table's best leaves 1.12
(docs/lookahead.md).

This stage plays a submission's agent on training episodes and, every ``--every`` steps, asks the screen what
losing each line the opponent may attack would leave: do-nothing first, then (where do-nothing is at ``--rho`` or
above) every table topology. Where the table's best is still at ``--rho`` or above, the loss is *hard*, and the
whole unitary topology space (each substation's topologies, at most ``--sample`` per substation, one fixed draw for
the run) is screened after it; the 50 best below the table's are kept. A greedy cover then picks up to ``--keep``
topologies (a pick must beat the table's best by ``MARGIN`` on a loss to count there): each time the one that lowers
the hard losses' best max rho the most in total (at least ``--min-gain``), counting only what it adds to the table
and to the remedies already picked.

With ``--install`` they are appended to the table of the submission's model folder and the policy's last layer
gets one column each (zero weights, a bias below every other logit): the policy's ranking of the table is
unchanged and the remedies come after it, where the search widens (``widen_rho``) once the policy's top-K leaves
the grid at 1.0 or above. Per-episode checkpoints: an interrupted call resumes.

    python -m training.remedies --submission submission --episodes 6 --seed 10200 --out runs/remedies_track1
    python -m training.remedies --submission submission --episodes 6 --seed 10200 --out runs/remedies_track1 --install
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from submission.actions import save_table
from submission.loader import find_model, make_agent
from submission.pipeline import next_dispatch
from submission.screen import Screen
from submission.threat import Opponent
from training.manifest import command_line, update_manifest
from training.scenarios import check_training_seed, make_env
from training.table_folder import finished_episodes, read_build, record_build, settings_error, write_atomic

#: the bias of an appended column, far below any logit (track 1's policy: |logit| <= 40.4 on its 672 labelled states)
LAST = -1.0e4
#: a topology remedies a hard loss when it leaves max rho this much below the table's best there
MARGIN = 1e-3


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--submission", type=Path, default=Path("submission"), help="its agent plays; --install: its table")
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset name or env folder (with an opponent)")
    p.add_argument("--episodes", type=int, default=6, help="training episodes, scenario = episode mod scenarios")
    p.add_argument("--seed", type=int, default=10200, help="env seed of episode 0 (>= 10000; episode i: seed + i)")
    p.add_argument("--every", type=int, default=12, help="steps between two looks (default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=-1, help="steps per episode at most (-1: the whole episode)")
    p.add_argument("--rho", type=float, default=1.0, help="a loss is hard when the table's best leaves this or more")
    p.add_argument("--sample", type=int, default=8000, help="topologies per substation at most (one fixed draw)")
    p.add_argument("--keep", type=int, default=8, help="remedies picked at most (default: %(default)s)")
    p.add_argument("--min-gain", type=float, default=0.05, help="total max-rho reduction a pick must bring")
    p.add_argument("--out", type=Path, required=True, help="work folder (resumable)")
    p.add_argument("--install", action="store_true", help="append the picks to the submission's model folder")
    args = p.parse_args(argv)
    problems = [f"--{k.replace('_', '-')} must be positive" for k in ("episodes", "every", "sample", "keep")
                if getattr(args, k) <= 0]  # fmt: skip
    if not 0 < args.rho < 10:
        problems.append(f"--rho {args.rho}: expected a max rho such as 1.0")
    try:
        check_training_seed(args.seed)
    except ValueError as exc:
        problems.append(f"--seed: {exc}")
    if problems:
        p.error("; ".join(problems))
    return args


def topology_space(action_space: Any, n_sub: int, sample: int, seed: int) -> tuple[list[Any], np.ndarray]:
    """Every substation's unitary topologies (at most ``sample`` each, drawn once from ``seed``), and their subs."""
    rng = np.random.default_rng(seed)
    actions, subs = [], []
    for sub in range(n_sub):
        found = action_space.get_all_unitary_topologies_set(action_space, sub_id=sub)
        if len(found) > sample:
            found = [found[i] for i in np.sort(rng.choice(len(found), size=sample, replace=False))]
        actions += found
        subs += [sub] * len(found)
    return actions, np.asarray(subs, dtype=np.int64)


def topology_key(action: Any) -> str:
    """A topology's identity: its set_bus vector (the same action built two ways has the same key)."""
    return "".join(str(int(x) + 1) for x in np.asarray(action.set_bus))


def finite(values: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, np.inf)


def look(obs: Any, agent: Any, space: Screen, space_actions: list, opponent: Opponent, rho: float, top: int) -> list:
    """The hard losses at ``obs``: per attackable line whose loss no table topology keeps below ``rho``, the
    table's best and the ``top`` best topologies of the space below it (as {space index: max rho}).

    One screen call per stage, every line in it a contingency (the rows' base flows are solved once for all: the
    values match one call per line to ~1e-13). A topology within ``MARGIN`` of the table's best is a copy of a
    table row (the space holds them), not a remedy, and is left out.
    """
    lines = [int(x) for x in opponent.lines if obs.line_status[x]]
    nd = next_dispatch(obs, agent.do_nothing)
    dn = agent.screen.score(obs, [agent.do_nothing], contingencies=lines, next_dispatch=nd).contingency_risk[0]
    keep = dn >= rho  # (NaN: the screen cannot model this state)
    if not keep.any():
        return []
    lines, dn = np.asarray(lines)[keep], dn[keep]
    everything = list(range(len(agent.table)))
    table = agent.screen.score(obs, agent.table.actions, everything, contingencies=lines.tolist(), next_dispatch=nd)
    table_best = np.minimum(dn, finite(table.contingency_risk).min(axis=0, initial=np.inf))
    keep = table_best >= rho
    if not keep.any():
        return []
    lines, dn, table_best = lines[keep], dn[keep], table_best[keep]
    rows = list(range(len(space_actions)))
    found = space.score(obs, space_actions, rows, contingencies=lines.tolist(), next_dispatch=nd)
    hard = []
    for j, line in enumerate(lines):
        risk = finite(found.contingency_risk[:, j])
        best = [int(i) for i in np.argsort(risk, kind="stable")[:top] if risk[i] < table_best[j] - MARGIN]
        hard.append({"line": int(line), "do_nothing": round(float(dn[j]), 5),
                     "table_best": round(float(table_best[j]), 5),
                     "better": {str(i): round(float(risk[i]), 5) for i in best}})  # fmt: skip
    return hard


def play(args: argparse.Namespace, episode: int, env: Any, agent: Any, space: Screen, space_actions: list) -> list:
    """One training episode played by the agent; the hard losses seen every ``--every`` steps."""
    opponent = Opponent.from_env(env)
    seed = check_training_seed(args.seed + episode)
    scenario = episode % len(env.chronics_handler.subpaths)
    obs = env.reset(seed=seed, options={"time serie id": scenario})
    agent.seed(seed)
    agent.reset(obs)
    records, reward, done = [], 0.0, False
    while not done and (args.max_steps < 0 or obs.current_step < args.max_steps):
        if obs.current_step % args.every == 0:
            for hard in look(obs, agent, space, space_actions, opponent, args.rho, top=50):
                records.append({"episode": episode, "mix": None, "seed": seed, "step": int(obs.current_step), **hard})
        obs, reward, done, _ = env.step(agent.act(obs, reward, done))
    return records


def cover(records: list[dict], keep: int, min_gain: float) -> list[tuple[int, float, int]]:
    """Greedy picks (space index, total max-rho reduction, hard losses it improves): each time the topology that
    lowers the hard losses' best the most, beyond the table and the picks before it."""
    current = np.array([r["table_best"] for r in records], dtype=np.float64)
    candidates: dict[int, dict[int, float]] = {}
    for row, r in enumerate(records):
        for index, value in r["better"].items():
            if value < r["table_best"] - MARGIN:  # the table's own rows are in the space too: ties are not remedies
                candidates.setdefault(int(index), {})[row] = value
    picks = []
    for _ in range(keep):
        gains = {i: sum(max(0.0, current[row] - v) for row, v in rows.items()) for i, rows in candidates.items()}
        if not gains:
            break
        best = min(gains, key=lambda i: (-gains[i], i))
        if gains[best] < min_gain:
            break
        improved = [row for row, v in candidates[best].items() if v < current[row]]
        for row in improved:
            current[row] = candidates[best][row]
        picks.append((best, round(float(gains[best]), 5), len(improved)))
        del candidates[best]
    return picks


def install(model_dir: Path, picks: list[tuple[int, float, int]], space_actions: list[Any], env: Any,
            entry: dict) -> list[int]:  # fmt: skip
    """Append the picks that are not already table rows to the model folder's table, one policy column each; the
    table rows added (none: the folder is left as it was, so a rerun of an installed build changes nothing)."""
    doc = json.loads((model_dir / "actions.json").read_text())
    known = {topology_key(env.action_space(d)) for d in doc["actions"]}
    added = []
    for index, gain, n in picks:
        action = space_actions[index]
        if topology_key(action) in known:
            continue
        doc["actions"].append(action.as_serializable_dict())
        added.append({"row": len(doc["actions"]) - 1, "gain": gain, "hard_losses": n})
        known.add(topology_key(action))
    if not added:
        return []
    meta = {**doc.get("meta", {}), "remedies": doc.get("meta", {}).get("remedies", []) + added}
    save_table(model_dir / "actions.json", doc["actions"], env.action_space, meta)
    files = ["actions.json"]
    weights = model_dir / "weights.npz"
    if weights.is_file():
        with np.load(weights) as stored:
            params = {k: stored[k] for k in stored.files}
        last = max(int(k[1:]) for k in params if k.startswith("W"))
        w, b = params[f"W{last}"], params[f"b{last}"]
        params[f"W{last}"] = np.concatenate([w, np.zeros((w.shape[0], len(added)), w.dtype)], axis=1)
        params[f"b{last}"] = np.concatenate([b, np.full(len(added), LAST, b.dtype)])
        np.savez(weights, **params)
        files.append("weights.npz")
    update_manifest(model_dir, "remedies", {**entry, "rows": added}, files)
    return [a["row"] for a in added]


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    started = time.perf_counter()
    settings = {k: getattr(args, k) for k in ("env", "seed", "every", "max_steps", "rho", "sample")}
    error = settings_error(args.out, settings, read_build(args.out).get("settings"))
    if error:
        raise SystemExit(error)
    env = make_env(args.env)
    if Opponent.from_env(env) is None:
        raise SystemExit(f"{args.env}: no attacking opponent this agent models, so no attack to find remedies for")
    agent = make_agent(env, str(args.submission))
    if agent.screen is None:
        raise SystemExit("the screen is off or lightsim2grid is unusable: nothing to screen with")
    agent.evaluate.budget.max_ms = None  # decisions by work alone: a resumed run plays the same episodes
    space_actions, _ = topology_space(env.action_space, env.n_sub, args.sample, args.seed)
    space = Screen.build(env.action_space, space_actions, env.parameters)
    args.out.mkdir(parents=True, exist_ok=True)
    record_build(args.out, 0.0, settings)  # the settings, before any loss is written
    done = finished_episodes(args.out)
    for episode in range(args.episodes):
        if (episode, None) in done:
            continue
        records = play(args, episode, env, agent, space, space_actions)
        with (args.out / "states.jsonl").open("a") as f:
            f.writelines(json.dumps(r) + "\n" for r in records)
        done.add((episode, None))
        write_atomic(args.out / "episodes_done.json", json.dumps(sorted(done)) + "\n")
        print(f"episode {episode} (seed {args.seed + episode}): {len(records)} hard losses", flush=True)
    states = args.out / "states.jsonl"
    records = [json.loads(line) for line in states.read_text().splitlines()] if states.is_file() else []
    records = [r for r in records if r["episode"] < args.episodes]
    picks = cover(records, args.keep, args.min_gain)
    names = np.asarray(env.name_line)
    summary = {
        "command": command_line(),
        "data": {**settings, "episodes": args.episodes, "hard_losses": len(records),
                 "lines": {str(names[k]): sum(r["line"] == k for r in records) for k in {r["line"] for r in records}}},
        "picks": [{"sub": int(space_actions[i].get_topological_impact()[1].argmax()), "gain": g, "hard_losses": n,
                   "action": space_actions[i].as_serializable_dict()} for i, g, n in picks],
        "wall_seconds": record_build(args.out, time.perf_counter() - started, settings)["wall_seconds"],
    }  # fmt: skip
    write_atomic(args.out / "remedies.json", json.dumps(summary, indent=1) + "\n")
    print(f"{len(records)} hard losses; {len(picks)} remedies: " + ", ".join(
        f"sub {p['sub']} (gain {p['gain']}, {p['hard_losses']} losses)" for p in summary["picks"]))  # fmt: skip
    if args.install:
        model_dir = find_model(env.action_space, args.submission)
        entry = {k: summary[k] for k in ("command", "data", "wall_seconds")}  # wall: every call on --out together
        rows = install(model_dir, picks, space_actions, env, entry)
        print(f"installed into {model_dir}: table rows {rows}")


if __name__ == "__main__":
    sys.exit(main())
