"""Could two topologies in a row have saved a lost episode? The best single table action and the best pair.

Replays the shipped agent on one evaluation episode (the env seeded as grid2op's Runner seeds it) up to a step,
typically the step an attack overloads the grid, then screens (``submission/screen.py``, the step's forecast
injections, the protections modelled) every table action the rules allow and every pair of them on two different
substations (the first of the pair among the ``--firsts`` best singles), and prints the best of each. A pair is
what two steps of the search could play, one substation a step, both judged here on the same forecast.

    python benchmarks/attack_pairs.py --seed 5 --scenario 1 --step 756
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from evaluation.inputs import UserError, check_seeds  # noqa: E402
from submission.loader import make_agent  # noqa: E402
from submission.rules import table_candidates  # noqa: E402
from training.scenarios import make_env  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset (default: %(default)s)")
    p.add_argument("--submission", default=str(ROOT / "submission"), help="submission folder (default: the repo's)")
    p.add_argument("--seed", type=int, required=True, help="env and agent seed of the episode (evaluation: 0-99)")
    p.add_argument("--scenario", type=int, required=True, help="time series id (evaluate.py: episode index mod 2)")
    p.add_argument("--step", type=int, required=True, help="replay the agent up to this step, then screen")
    p.add_argument("--firsts", type=int, default=40, help="best singles that open a pair (default: %(default)s)")
    p.add_argument("--show", type=int, default=5, help="best singles and pairs printed (default: %(default)s)")
    return p.parse_args(argv)


def replay(env, agent, seed: int, scenario: int, step: int):
    """The observation at ``step`` of the episode, played by ``agent`` as grid2op's Runner plays it."""
    obs = env.reset(seed=seed, options={"time serie id": scenario})
    agent.seed(seed)
    agent.reset(obs)
    reward, done = 0.0, False
    for t in range(step):
        obs, reward, done, _ = env.step(agent.act(obs, reward, done))
        if done:
            raise SystemExit(f"the episode ended at step {t + 1}, before step {step}")
    return obs


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        check_seeds([args.seed])
    except UserError as exc:
        raise SystemExit(f"--seed: {exc}") from None
    env = make_env(args.env)
    agent = make_agent(env, args.submission)
    if agent.screen is None:
        raise SystemExit("the screen is off or lightsim2grid is unusable: nothing to screen with")
    obs = replay(env, agent, args.seed, args.scenario, args.step)
    over = np.flatnonzero(obs.rho > 1.0)
    print(f"step {args.step}: max rho {obs.rho.max():.3f}; over 1: " + ", ".join(
        f"{env.name_line[i]} {obs.rho[i]:.3f}" for i in over))  # fmt: skip
    found = list(table_candidates(obs, agent.table, np.arange(len(agent.table)), env.action_space))
    labels, actions = [label for label, _ in found], [action for _, action in found]
    risk = agent.screen.score(obs, actions).risk
    risk = np.where(np.isfinite(risk), risk, np.inf)
    do_nothing = agent.screen.score(obs, [env.action_space({})]).risk[0]
    order = np.argsort(risk, kind="stable")
    print(f"do-nothing {do_nothing:.3f}; {len(actions)} table actions, best: " + ", ".join(
        f"{labels[i]} {risk[i]:.3f}" for i in order[: args.show]))  # fmt: skip
    subs = [int(agent.table.sub_ids[int(label.split(":", 1)[1])]) for label in labels]  # one substation each
    pairs, names = [], []
    for i in order[: args.firsts]:
        for j in range(len(actions)):
            if subs[i] != subs[j]:
                pairs.append(actions[i] + actions[j])
                names.append(f"{labels[i]} then {labels[j]}")
    pair_risk = agent.screen.score(obs, pairs).risk
    pair_risk = np.where(np.isfinite(pair_risk), pair_risk, np.inf)
    best = np.argsort(pair_risk, kind="stable")[: args.show]
    print(f"{len(pairs)} pairs, best: " + ", ".join(f"{names[k]} {pair_risk[k]:.3f}" for k in best))
    print(f"pairs below 1.0: {int((pair_risk < 1.0).sum())}, below 1.1: {int((pair_risk < 1.1).sum())}")


if __name__ == "__main__":
    main()
