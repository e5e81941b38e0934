"""The submission and do-nothing under the same attacks: each replayed with the attacks the other one suffered.

grid2op's opponent (``WeightedRandomOpponent`` on track 1) draws the line it cuts with odds that follow the line
loadings, so an agent that changes the flows also changes which line is attacked: a scored episode compares the
agent and do-nothing under different attacks. This tool removes that luck from one logged episode:

    python evaluate.py --env ENV --seeds S --logs runs/logs          # logs the submission and do-nothing
    python -m evaluation.same_attacks --env ENV --logs runs/logs/seed_S [--submission DIR]

reads the attacks of both logged episodes (``Timeline.attacks``), plays each player again on the same scenario and
seed with a :class:`ScheduledOpponent` that makes exactly the other's attacks (the env's own opponent settings,
budget and cooldown kept), and prints the steps each one lasts under its own and under the other's attacks (played
no further than the other's episode, or the attack running when it ended, lasted: its attacks are not known
beyond). The first column replays the logged episodes (a check that the replay is exact). It also prints, for each
attack, the odds the opponent gave its line on each player's logged flows at that step: where they differ, the
draw that fell on one player's line could have fallen elsewhere on the other's; and, per attack step, the range the
opponent's one uniform number lay in, given the line each player's flows drew with it.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
from grid2op.Agent import DoNothingAgent
from grid2op.Episode import EpisodeData
from grid2op.Opponent import BaseOpponent

from submission.threat import Opponent
from training import scenarios

from .episodes import Timeline, only_episode, read_timeline
from .inputs import UserError
from .loading import build_agent, import_submission, submission_dir
from .scoring import AGENTS as PLAYERS  # the players of an ``evaluate.py --logs`` seed folder, its sub-folders


class ScheduledOpponent(BaseOpponent):
    """An opponent that cuts given lines at given steps: ``schedule`` is ``[(step, line name, duration)]``, the
    attack made on the observation of ``step`` (the line is out from observation ``step + 1`` on)."""

    def __init__(self, action_space: Any) -> None:
        super().__init__(action_space)
        self._at: dict[int, tuple[int, int]] = {}

    def init(self, partial_env: Any, schedule: list | tuple = (), **kwargs: Any) -> None:
        index = {str(name): i for i, name in enumerate(partial_env.name_line)}
        unknown = [line for _, line, _ in schedule if line not in index]
        if unknown:
            raise ValueError(f"scheduled attacks on lines this grid does not have: {unknown}")
        self._at = {int(step): (index[line], int(duration)) for step, line, duration in schedule}

    def attack(
        self,
        observation: Any,
        agent_action: Any = None,
        env_action: Any = None,
        budget: Any = None,
        previous_fails: Any = False,
    ) -> tuple[Any, int | None]:
        if observation is None:
            return None, None
        hit = self._at.get(int(observation.current_step))
        if hit is None:
            return None, None
        line, duration = hit
        return self.action_space({"set_line_status": [(line, -1)]}), duration


def schedule(timeline: Timeline, max_duration: int) -> list[tuple[int, str, int]]:
    """``[(step, line, duration)]`` of a logged episode's attacks; one still running when the episode ended is
    given the env's whole attack duration (it would have gone on)."""
    attacks = []
    for first, last, line in timeline.attacks:
        duration = max_duration if last >= timeline.steps else last - first + 1
        attacks.append((first - 1, line, duration))
    return attacks


def scheduled_env(env_source: str, kwargs: dict, attacks: list) -> Any:
    """The env made from ``env_source`` with a :class:`ScheduledOpponent` making ``attacks``; ``kwargs``: the
    env's own ``get_kwargs()`` (its opponent's other settings are kept: the agent reads them)."""
    settings = dict(kwargs.get("kwargs_opponent") or {}) | {"schedule": attacks}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenarios.make_env(env_source, opponent_class=ScheduledOpponent, kwargs_opponent=settings)


def play(env: Any, scenario: str, seed: int, make_player: Any, max_step: int | None) -> int:
    """Steps one player lasts in ``env`` (closed after) on ``scenario`` with env and agent seed ``seed``."""
    try:
        options = {"time serie id": scenario} | ({"max step": max_step} if max_step else {})
        obs = env.reset(seed=seed, options=options)
        agent = make_player(env)
        agent.seed(seed)
        agent.reset(obs)
        reward, done, steps = env.reward_range[0], False, 0
        while not done:
            obs, reward, done, _ = env.step(agent.act(obs, reward, done))
            steps += 1
        return steps  # as the Runner counts them (nb_timestep_played): the game-over step included
    finally:
        env.close()


def draw_interval(lines: np.ndarray, odds: np.ndarray, line: int) -> tuple[float, float] | None:
    """The uniform numbers u in [0, 1) for which a draw on ``odds`` (over ``lines``, in the opponent's order) takes
    ``line``: grid2op's ``WeightedRandomOpponent`` draws with numpy's ``RandomState.choice(lines, p=odds)``, which
    takes the first line whose cumulative odds exceed one uniform number. None when ``line`` is not among ``lines``
    or every odd is zero."""
    at = np.flatnonzero(np.asarray(lines) == line)
    cdf = np.cumsum(np.asarray(odds, dtype=np.float64))
    if not at.size or not cdf.size or cdf[-1] <= 0:
        return None
    cdf /= cdf[-1]
    k = int(at[0])
    return (float(cdf[k - 1]) if k else 0.0), float(cdf[k])


def draw_odds(logs: Path, opponent: Opponent | None, attacks: dict) -> tuple[list[dict], list[dict]]:
    """(odds, draws) of the attacks of either player (``attacks``: :func:`schedule`'s, by player). Empty for
    another opponent (None).

    - odds: per attacked line and step, the odds the opponent gave it on each player's logged observation of the
      step, as grid2op's ``WeightedRandomOpponent`` draws (:meth:`~submission.threat.Opponent.odds`: rho /
      ``rho_normalization`` among the connected attack lines), and the uniform numbers that take it there
      (:func:`draw_interval`); None where that player's episode had ended or the line was out.
    - draws: per attack step, the line each player's draw took and the uniform numbers that take all of them. The
      opponent's random numbers do not depend on the flows (its attack steps are the same for both players), so
      one number drew every line of the step and lies in that range (None: it would be empty, and the players were
      not drawn alike)."""
    if opponent is None:
        return [], []
    episodes = {who: EpisodeData.from_disk(str(logs / who), only_episode(logs / who)) for who in PLAYERS}
    names = list(episodes[PLAYERS[0]].observations.helper.name_line)
    odds_of, draws = [], []
    for step, line in sorted({(step, line) for who in PLAYERS for step, line, _ in attacks[who]}):
        odds, where = {}, {}
        index = names.index(line)
        for who, episode in episodes.items():
            odds[who] = where[who] = None
            if step < min(len(episode.observations), int(episode.meta["nb_timestep_played"])):
                lines, shares = opponent.odds(episode.observations[step])
                drawn = np.flatnonzero(lines == index)
                if drawn.size and shares.sum() > 0:
                    odds[who] = round(float(shares[drawn[0]]), 4)
                    where[who] = draw_interval(lines, shares, index)
        odds_of.append({"step": step, "line": line, "odds": odds, "interval": where})
    for step in sorted({step for who in PLAYERS for step, _, _ in attacks[who]}):
        took = {who: line for who in PLAYERS for at, line, _ in attacks[who] if at == step}
        ranges = [e["interval"][who] for e in odds_of if e["step"] == step for who in took if took[who] == e["line"]]
        u = None
        if ranges and all(ranges):
            low, high = max(r[0] for r in ranges), min(r[1] for r in ranges)
            u = [round(low, 4), round(high, 4)] if low < high else None
        draws.append({"step": step, "lines": took, "u": u})
    return odds_of, draws


def submission_maker(module: Any, folder: Path, logged_env: Any) -> Any:
    """A player maker that builds the submission on ``logged_env``, the env the logs were played on, whatever env it
    then plays in: the agent models the opponent it was logged against (the guard reads its settings from the env at
    load, and stays off in front of a :class:`ScheduledOpponent`), so that its replay under its own attacks is
    exact."""
    return lambda env: build_agent(module, logged_env, folder)


def compare(env_source: str, logs: Path, seed: int, submission: Path, max_step: int | None = None) -> dict:
    """Steps of each player under its own logged attacks and under the other's."""
    with ExitStack() as stack:
        folder = submission_dir(submission, stack)
        module = import_submission(folder)
        logged_env = scenarios.make_env(env_source)
        stack.callback(logged_env.close)
        kwargs = logged_env.get_kwargs()
        max_duration = int(kwargs.get("opponent_attack_duration") or 0)
        scenario = only_episode(logs / PLAYERS[0])
        timelines = {who: read_timeline(logs / who) for who in PLAYERS}
        attacks = {who: schedule(timelines[who], max_duration) for who in PLAYERS}
        makers = {
            "submission": submission_maker(module, folder, logged_env),
            "do-nothing": lambda env: DoNothingAgent(env.action_space),
        }
        logged = {who: timelines[who].steps for who in PLAYERS}
        # a player's attacks are known up to the end of its episode, or of the attack running when it ended
        known = {who: max([logged[who]] + [step + 1 + length for step, _, length in attacks[who]]) for who in PLAYERS}
        if max_step:
            known = {who: min(steps, max_step) for who, steps in known.items()}
        result = {"scenario": scenario, "seed": seed, "attacks": attacks, "players": {}}
        result["odds"], result["draws"] = draw_odds(logs, Opponent.from_env(logged_env), attacks)

        def under(player: str, attacker: str, limit: int | None) -> int:
            """Steps ``player`` lasts under ``attacker``'s attacks."""
            env = scheduled_env(env_source, kwargs, attacks[attacker])
            return play(env, scenario, seed, makers[player], limit)

        for who in PLAYERS:
            other = PLAYERS[1 - PLAYERS.index(who)]
            result["players"][who] = {
                "logged": logged[who],
                "own_attacks": under(who, who, max_step),
                "other_attacks": under(who, other, known[other]),
            }
        return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, help="the env the logs were played on (name or folder)")
    parser.add_argument("--logs", required=True, type=Path, help="an evaluate.py --logs seed folder (seed_S)")
    parser.add_argument("--seed", type=int, help="the episode's seed (default: from the folder name seed_S)")
    parser.add_argument("--submission", default="submission", help="the submission that was logged")
    parser.add_argument("--max-step", type=int, help="the --max-step the logs were played with")
    parser.add_argument("--json", type=Path, help="also write the result here")
    args = parser.parse_args(argv)
    try:
        if not all((args.logs / who).is_dir() for who in PLAYERS):
            raise UserError(f"{args.logs} is not an evaluate.py --logs seed folder (needs {' and '.join(PLAYERS)}/)")
        seed, named = args.seed, args.logs.name.removeprefix("seed_")
        if seed is None:
            if not named.isdigit():
                raise UserError(f"no seed in the folder name {args.logs.name!r} (seed_S): give --seed")
            seed = int(named)
        result = compare(args.env, args.logs, seed, Path(args.submission), args.max_step)
    except (UserError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{result['scenario']}, seed {seed}: steps lasted")
    print(f"{'player':<12}{'logged':>8}{'own attacks':>14}{'other attacks':>15}")
    for who, steps in result["players"].items():
        print(f"{who:<12}{steps['logged']:>8}{steps['own_attacks']:>14}{steps['other_attacks']:>15}")
    for who in PLAYERS:
        print(f"{who}'s attacks: {result['attacks'][who]}")
    for drawn in result["odds"]:
        odds = ", ".join(f"{who} {'-' if p is None else f'{p:.3f}'}" for who, p in drawn["odds"].items())
        print(f"step {drawn['step']}, {drawn['line']}: its odds on each player's flows: {odds}")
    for draw in result["draws"]:
        took = ", ".join(f"{who} {line}" for who, line in draw["lines"].items())
        where = "unknown" if draw["u"] is None else f"in [{draw['u'][0]:.4f}, {draw['u'][1]:.4f})"
        print(f"step {draw['step']}: the draw's uniform number {where}; it took {took}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
