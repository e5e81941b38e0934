"""Imitation labels from the screen: the risk of every table action at the critical states the shipped agent meets.

``training/action_set.py`` labels the states of its own brute force with ``obs.simulate`` (a few hundred states,
the actions its budget reached). With the screen (``submission/screen.py``, ~0.05-0.1 ms a row) every table action
can be scored at every critical state, so this harvester plays training episodes (env seeds >= 10000, below the
validation seeds) with the agent of a model folder as it ships (its screen, or one built for the labels when its
config has none) and, at each state whose max rho reaches ``--critical-rho`` (or where do-nothing's forecast ends
the game), screens the whole table on the next step's forecast: the same risk the search ranks by (max rho after
the protections, the losses of lines due for maintenance included; inf for a game over, NaN where the screen cannot
model a row). The states are the agent's own, so the labels cover what it meets (DAgger's idea). Written in
``labels.npz``'s format (``features``, ``risks``, ``do_nothing_risk``; NaN for do-nothing when it ends the game),
which ``training.pretrain`` reads, one file or several.

    python -m training.labels --env l2rpn_neurips_2020_track1 --episodes 16 --seed 11000 \\
        --out runs/labels_track1_screen/labels.npz
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from submission.features import extract  # noqa: E402
from submission.loader import find_model, load_agent, read_config  # noqa: E402
from submission.rules import table_candidates  # noqa: E402
from submission.screen import Screen  # noqa: E402
from submission.search import Candidate, screen_candidates  # noqa: E402
from training.manifest import command_line, git_commit  # noqa: E402
from training.scenarios import VALIDATION_SEED_START, check_training_seed, make_env, mixes  # noqa: E402


def label_state(screen: Any, table: Any, obs: Any, action_space: Any, due: list[int]) -> tuple[np.ndarray, float]:
    """(risk of every table action, do-nothing's risk) at ``obs``, screened; NaN where the rules strip an action
    to nothing or the screen cannot model it; do-nothing NaN when it ends the game."""
    candidates = [Candidate("do-nothing", action_space({}))]
    for label, action in table_candidates(obs, table, np.arange(len(table)), action_space):
        index = int(label.split(":", 1)[1])
        candidates.append(Candidate(label, action, index if action is table[index] else None))
    screened, _ = screen_candidates(obs, screen, candidates, due)
    risks = np.full(len(table), np.nan, dtype=np.float32)
    indices = [int(c.label.split(":", 1)[1]) for c in candidates[1:]]
    risks[indices] = screened.risk[1:]
    dn = float(screened.risk[0])
    return risks, (dn if np.isfinite(dn) else np.nan)


def play(env: Any, agent: Any, screen: Any, seed: int, scenario: int, args: argparse.Namespace, features: list[str]):
    """One episode of ``agent`` from the start of ``scenario`` (at most ``args.max_steps`` steps when positive):
    (features, risks, do-nothing risk) per critical state."""
    obs = env.reset(seed=seed, options={"time serie id": scenario})
    agent.seed(seed)
    agent.reset(obs)
    states, reward, done, steps = [], 0.0, False, 0
    while not done and (args.max_steps <= 0 or steps < args.max_steps):
        risks, dn = None, None
        if float(np.max(obs.rho)) >= args.critical_rho:
            risks, dn = label_state(screen, agent.table, obs, env.action_space, agent.due_lines(obs))
        else:
            dn_risk = screen_candidates(obs, screen, [Candidate("do-nothing", env.action_space({}))], [])[0]
            if not np.isfinite(dn_risk.risk[0]):  # do-nothing's forecast ends the game
                risks, dn = label_state(screen, agent.table, obs, env.action_space, agent.due_lines(obs))
        if risks is not None:
            states.append((extract(obs, features).astype(np.float32), risks, dn))
        obs, reward, done, _ = env.step(agent.act(obs, reward, done))
        steps += 1
    return states


def harvest(args: argparse.Namespace) -> dict:
    """Play the episodes and write the labels; the summary (also written as ``labels.json`` beside them)."""
    root = make_env(args.env)
    envs = mixes(root)
    start, rows, per_episode = time.time(), [], []
    jobs = [(mix, e) for mix in envs for e in range(args.episodes)]
    for mix, e in tqdm(jobs, desc="episodes"):
        env = envs[mix]
        model = Path(args.model_dir) if args.model_dir else find_model(env.action_space, ROOT / "submission")
        agent = load_agent(env.action_space, model, parameters=env.parameters)
        screen = agent.screen or Screen.build(env.action_space, agent.table.actions, env.parameters)
        if screen is None:
            raise SystemExit("the screen is unusable here (lightsim2grid / LightSimBackend): no labels")
        n_scenarios = len(env.chronics_handler.real_data.subpaths)
        seed = args.seed + e
        features = read_config(model)["features"]
        states = play(env, agent, screen, seed, e % n_scenarios, args, features)
        rows += states
        per_episode.append({"mix": mix, "episode": e, "seed": seed, "scenario": e % n_scenarios, "states": len(states)})
    if not rows:
        raise SystemExit("no critical state met: play more episodes or lower --critical-rho")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    features, risks = (np.stack([r[k] for r in rows]) for k in (0, 1))
    dn = np.asarray([r[2] for r in rows], dtype=np.float32)
    np.savez_compressed(out, features=features, risks=risks, do_nothing_risk=dn)
    summary = {
        "command": command_line(),
        "commit": git_commit(),
        "env": args.env,
        "model_dir": str(model),
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "critical_rho": args.critical_rho,
        "max_steps": args.max_steps,
        "n_states": len(rows),
        "episodes": per_episode,
        "wall_seconds": round(time.time() - start, 1),
    }
    (out.parent / "labels.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="dataset by name or folder (a bundled test env, a *_small download)")
    p.add_argument("--model-dir", default=None, help="model folder whose agent plays; default: the env grid's")
    p.add_argument("--episodes", type=int, default=16, help="episodes (per mix); episode i plays scenario i mod n")
    p.add_argument("--seed", type=int, default=11000, help="first env seed (>= 10000, below the validation seeds)")
    p.add_argument("--critical-rho", type=float, default=0.9, help="label the states whose max rho reaches this")
    p.add_argument("--max-steps", type=int, default=-1, help="steps per episode at most (-1: to the end)")
    p.add_argument("--out", required=True, help="labels.npz to write (labels.json beside it)")
    args = p.parse_args(argv)
    try:
        check_training_seed(args.seed)
    except ValueError as exc:
        p.error(str(exc))
    if args.seed + args.episodes > VALIDATION_SEED_START:
        p.error(f"--seed + --episodes must stay below the validation seeds ({VALIDATION_SEED_START})")
    if args.episodes <= 0:
        p.error("--episodes must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    summary = harvest(parse_args(argv))
    print(f"{summary['n_states']} critical states labelled in {summary['wall_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
