"""Did the agent end an episode before do-nothing by its play, or by the opponent's draw? Both, under the same attacks.

grid2op's ``WeightedRandomOpponent`` draws the attacked line with one random number against odds proportional to
the lines' loading, so an agent whose flows differ from do-nothing's can be attacked on another line at the same
step of the same seed: "shorter than do-nothing" in ``evaluate.py`` compares two episodes with different attacks.
This replays each episode four times (the env seeded as grid2op's Runner seeds it; the agent without its act time
limit, so that every replay plays the same episode):

1. the agent with the env's opponent: its end and its attacks (line, first step out);
2. do-nothing with the env's opponent: its end and attacks;
3. do-nothing under the agent's attacks (the same lines out at the same steps, for the opponent's duration);
4. the agent under do-nothing's attacks.

Columns 3 and 4 come from a copy of the env whose opponent (:class:`ScheduledOpponent`) attacks exactly the given
schedule and nothing else. The agent is built on the real env, so that it reads the real opponent's settings.

    python benchmarks/same_attacks.py --seed 50445 --scenario 1
    python benchmarks/same_attacks.py --shorter runs/val/*.json     # every episode that ended before do-nothing
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from grid2op.Action import PowerlineSetAction  # noqa: E402
from grid2op.Agent import DoNothingAgent  # noqa: E402
from grid2op.Opponent import BaseActionBudget, BaseOpponent  # noqa: E402

from benchmarks.attack_pairs import _scenario, attacks  # noqa: E402
from evaluation.inputs import UserError, check_seeds  # noqa: E402
from submission.loader import make_agent  # noqa: E402
from training.scenarios import make_env  # noqa: E402

#: an attack schedule: (the first observation step with the line out, the line's name), as ``attacks`` records them
Schedule = list[tuple[int, str]]


class ScheduledOpponent(BaseOpponent):
    """An opponent that attacks the lines of :attr:`schedule` at its steps, each for the env's attack duration, and
    nothing else. A schedule entry ``(s, line)`` puts the line out in the observation of step ``s``: the attack is
    played by the env's step from observation ``s - 1``."""

    def __init__(self, action_space) -> None:
        BaseOpponent.__init__(self, action_space)
        self.schedule: dict[int, str] = {}

    def init(self, partial_env, lines_attacked=(), **kwargs) -> None:
        self._set_line_id(list(lines_attacked))
        self._prebuild_action()

    def reset(self, initial_budget) -> None:
        pass

    def attack(self, observation, agent_action, env_action, budget, previous_fails):
        line = None if observation is None else self.schedule.get(int(observation.current_step) + 1)
        if line is None:
            return None, 0
        return self.action_space({"set_line_status": [(line, -1)]}), None  # None: the env's attack duration


def scheduled_env(name: str, real) -> object:
    """``name``'s env with a :class:`ScheduledOpponent` on ``real``'s attackable lines and attack duration, budget
    and cooldown out of the way (the schedule alone decides)."""
    kwargs = getattr(real, "_kwargs_opponent", None) or {}
    if "lines_attacked" not in kwargs or int(getattr(real, "_opponent_attack_duration", 0)) <= 0:
        raise SystemExit(f"{name}: its opponent attacks no lines; there is no draw to compare")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_env(
            name, opponent_class=ScheduledOpponent, kwargs_opponent={"lines_attacked": list(kwargs["lines_attacked"])},
            opponent_attack_duration=int(real._opponent_attack_duration), opponent_attack_cooldown=1,
            opponent_budget_per_ts=1e6, opponent_init_budget=1e9, opponent_action_class=PowerlineSetAction,
            opponent_budget_class=BaseActionBudget,
        )  # fmt: skip


def under(env, agent, seed: int, scenario: int | str, schedule: Schedule) -> int:
    """The step at which ``agent`` ends the episode in ``env`` (a :func:`scheduled_env`) under ``schedule``; the
    env's attacks are checked against the schedule."""
    env._oppSpace.opponent.schedule = {int(step): str(line) for step, line in schedule}
    end, seen = attacks(env, agent, seed, scenario)
    expected = [(int(step), str(line)) for step, line in schedule if step <= end]
    if seen != expected:
        raise RuntimeError(f"seed {seed}: the scheduled attacks {expected} were played as {seen}")
    return end


def compare(real, forced, agent, seed: int, scenario: int | str) -> dict:
    """The four replays of one episode (module docstring)."""
    do_nothing = DoNothingAgent(real.action_space)
    agent_end, agent_attacks = attacks(real, agent, seed, scenario)
    dn_end, dn_attacks = attacks(real, do_nothing, seed, scenario)
    return {
        "seed": seed, "scenario": scenario, "agent": agent_end, "agent_attacks": agent_attacks,
        "do_nothing": dn_end, "do_nothing_attacks": dn_attacks,
        "do_nothing_under_agents": under(forced, do_nothing, seed, scenario, agent_attacks),
        "agent_under_do_nothings": under(forced, agent, seed, scenario, dn_attacks),
    }  # fmt: skip


def shorter_episodes(paths: list[Path]) -> list[dict]:
    """The episodes of ``evaluate.py --json`` files that ended before do-nothing's."""
    found = []
    for path in paths:
        try:
            episodes = json.loads(path.read_text())["episodes"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"{path}: not an evaluate.py --json file ({exc!r})") from None
        found += [e for e in episodes if e["steps"] < e["do_nothing_steps"]]
    return found


def _attacks(schedule: Schedule) -> str:
    return ", ".join(f"{line} ({step})" for step, line in schedule) or "none"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset (default: %(default)s)")
    p.add_argument("--submission", default=str(ROOT / "submission"), help="submission folder (default: the repo's)")
    p.add_argument("--seed", type=int, help="env and agent seed of the episode")
    p.add_argument("--scenario", help="time series id or name (evaluate.py: episode index mod 2)")
    p.add_argument("--shorter", nargs="+", type=Path, help="evaluate.py --json files: every episode shorter than DN")
    args = p.parse_args(argv)
    if args.shorter is None and (args.seed is None or args.scenario is None):
        p.error("give --seed and --scenario, or --shorter")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.shorter is None:
        episodes = [{"seed": args.seed, "scenario": _scenario(args.scenario)}]
    else:
        episodes = shorter_episodes(args.shorter)
    try:
        check_seeds([int(e["seed"]) for e in episodes])
    except UserError as exc:
        raise SystemExit(f"seeds: {exc}") from None
    real = make_env(args.env)
    forced = scheduled_env(args.env, real)
    agent = make_agent(real, args.submission)
    agent.evaluate.budget.max_ms = None  # decisions by work alone: every replay of an episode plays it the same way
    print("| seed | scenario | agent: end, attacks (first step out) | do-nothing: end, attacks "
          "| do-nothing under the agent's attacks | the agent under do-nothing's |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    rows = []
    for episode in episodes:
        row = compare(real, forced, agent, int(episode["seed"]), episode["scenario"])
        rows.append(row)
        print(f"| {row['seed']} | {row['scenario']} | {row['agent']}: {_attacks(row['agent_attacks'])} "
              f"| {row['do_nothing']}: {_attacks(row['do_nothing_attacks'])} | {row['do_nothing_under_agents']} "
              f"| {row['agent_under_do_nothings']} |", flush=True)  # fmt: skip
    mine = sum(r["agent"] < r["do_nothing_under_agents"] for r in rows)
    theirs = sum(r["agent_under_do_nothings"] < r["do_nothing"] for r in rows)
    print(
        f"\n{len(rows)} episodes; the agent ends before do-nothing under the agent's attacks in {mine}, "
        f"under do-nothing's in {theirs}"
    )


if __name__ == "__main__":
    main()
