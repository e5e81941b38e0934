"""What could an outlook give the guard? The shipped agent with the guard's post-attack losses also priced on
injections some steps ahead, read from the env's chronics (the true future, which no agent has): an upper bound
for any outlook the guard could be given (docs/lookahead.md, the guard's losses on a trend of the next hours).

Each guard screen (``Pipeline._contingency_excess``) is also run on the injections ``--ahead`` steps ahead, and
each loss is taken at its worst of t+1 and those. ``--knows`` says what the oracle is given: every injection
(``all``); the loads, with the dispatchable units following the load's change in proportion to their output
(``loads``); the loads and renewables, the dispatchable units following the rest (``renewables``); the loads and
the dispatchable schedules, renewables kept (``schedules``). The oracle's rows are not counted in the work budget.

Episodes are replayed as ``benchmarks/attack_pairs.py`` replays them (grid2op's Runner seeding, the act time limit
off): episode i of ``--seeds`` plays scenario i mod the env's scenario count, as one ``evaluate.py --seeds`` run
would. One JSON line an episode: the seed, the steps survived, and the steps without the oracle with
``--baseline``.

    python benchmarks/guard_oracle.py --seeds 50737 50777 --scenario 1
    python benchmarks/guard_oracle.py --seeds 50900-50999 --knows loads --baseline
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.attack_pairs import attacks, screening_agent  # noqa: E402
from evaluation.inputs import UserError, parse_seeds  # noqa: E402
from submission import risk  # noqa: E402
from submission.loader import make_agent  # noqa: E402

KNOWS = ("all", "loads", "renewables", "schedules")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset (default: %(default)s)")
    p.add_argument("--submission", default=str(ROOT / "submission"), help="submission folder (default: the repo's)")
    p.add_argument("--seeds", nargs="+", required=True, help="env and agent seeds: integers and ranges ('0-9')")
    p.add_argument("--scenario", type=int, help="play every seed on this time series (default: as evaluate.py)")
    p.add_argument("--ahead", nargs="+", type=int, default=[12, 24, 36], help="steps ahead (default: 12 24 36)")
    p.add_argument("--knows", choices=KNOWS, default="all", help="what the oracle is given (default: all)")
    p.add_argument("--baseline", action="store_true", help="also replay each episode without the oracle")
    args = p.parse_args(argv)
    if min(args.ahead) < 1:
        p.error("--ahead: steps ahead must be >= 1")
    try:
        args.seeds = parse_seeds(args.seeds)
    except UserError as exc:
        p.error(f"--seeds: {exc}")
    return args


def injections_ahead(env: Any, obs: Any, ahead: int, knows: str) -> tuple | None:
    """(generator schedules, load p, load q) ``ahead`` steps after ``obs``, as ``knows`` says; None past the
    episode's last step."""
    data = env.chronics_handler.real_data.data
    t = int(data.current_index) + ahead
    if t >= data.load_p.shape[0]:
        return None
    load_p, load_q, true = (np.asarray(x[t], dtype=np.float64) for x in (data.load_p, data.load_q, data.prod_p))
    if knows == "all":
        return true, load_p, load_q
    schedule = np.asarray(obs.gen_p, dtype=np.float64) - np.asarray(obs.actual_dispatch, dtype=np.float64)
    dispatchable = np.asarray(obs.gen_redispatchable, dtype=bool)
    if knows == "schedules":
        return np.where(dispatchable, true, schedule), load_p, load_q
    share = np.where(dispatchable, np.clip(schedule, 0.0, None), 0.0)
    share = share / share.sum()
    rest = load_p.sum() - float(np.sum(obs.load_p))
    if knows == "renewables":
        rest -= float(np.sum((true - schedule)[~dispatchable]))
        schedule = np.where(dispatchable, schedule, true)
    return np.clip(schedule + rest * share, 0.0, np.asarray(obs.gen_pmax, dtype=np.float64)), load_p, load_q


def give_oracle(agent: Any, env: Any, ahead: list[int], knows: str) -> None:
    """Wrap the agent's guard screen: each loss also at its worst over the injections ``ahead`` steps ahead."""
    pipeline = agent.pipeline
    plain = pipeline._contingency_excess

    def excess(step, actions, lines, odds, limits=None, odds_of=None):
        found = plain(step, actions, lines, odds, limits, odds_of)
        if found is None:
            return None
        cont, before, own, weights = found
        for h in ahead:
            injections = injections_ahead(env, step.obs, h, knows)
            if injections is None:
                continue
            later = pipeline.scorer.screen.score(
                step.obs, actions, None, [int(x) for x in lines], next_dispatch=step.next_dispatch,
                approximate_redispatch=True, injections=injections,
            )  # fmt: skip
            c = np.where(np.isinf(later.contingency_risk), risk.GAME_OVER_CONTINGENCY, later.contingency_risk)
            cont = np.where(np.asarray(later.supported, dtype=bool)[:, None], np.fmax(cont, c), cont)
        limits = np.full(len(lines), pipeline.settings.guard_limit) if limits is None else limits
        return cont, np.where(np.isfinite(before), pipeline._excess(cont, weights, limits), np.inf), own, weights

    pipeline._contingency_excess = excess


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env, oracle = screening_agent(args.env, args.submission, args.seeds)
    give_oracle(oracle, env, args.ahead, args.knows)
    plain = make_agent(env, args.submission) if args.baseline else None
    if plain is not None:
        plain.evaluate.budget.max_ms = None
    n = len(env.chronics_handler.available_chronics())  # as evaluation/scoring.py counts the scenarios
    for i, seed in enumerate(args.seeds):
        scenario = args.scenario if args.scenario is not None else i % n
        steps = attacks(env, oracle, seed, scenario)[0]
        row = {"seed": seed, "scenario": scenario, "knows": args.knows, "steps": steps}
        if plain is not None:
            row["without"] = attacks(env, plain, seed, scenario)[0]
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
