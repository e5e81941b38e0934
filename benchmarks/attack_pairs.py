"""Could topologies have saved a lost episode? The best single table action and the best pair, after the attack
and before it.

Replays the shipped agent on one episode (the env seeded as grid2op's Runner seeds it; without the act time limit,
so that every replay is the same episode, as an evaluation whose steps never ran out of time played it) up to a
step, typically the step an attack overloads the grid, then screens (``submission/screen.py``, the step's forecast
injections, the protections modelled) every table action the rules allow and every pair of them on two different
substations (the first of the pair among the ``--firsts`` best singles), and prints the best of each. A pair is
what two steps of the search could play, one substation a step, both judged here on the same forecast.

With ``--contingency LINE`` the candidates are judged *before* an attack: each is screened also after losing LINE,
and ranked by that loading among those that keep the grid itself below ``--quiet-rho`` (what a topology prepared
on a quiet step would leave the attack).

With ``--lost`` the same two questions are asked of every lost episode in ``evaluate.py --json`` files: the
episode is replayed to find the attack that began at most ``--within`` steps before its end, then screened at the
step before that attack (``--contingency`` on the attacked line: prepared) and at the attack's first step (the
correction), one markdown row an episode.

    python benchmarks/attack_pairs.py --seed 5 --scenario 1 --step 756
    python benchmarks/attack_pairs.py --seed 5 --scenario 1 --step 755 --contingency 62_63_160
    python benchmarks/attack_pairs.py --lost runs/val/t1_*.json          # validation episodes (seeds >= 10000)
    python benchmarks/attack_pairs.py --seed 50753 --scenario 1 --step 99 --space 70000   # the whole topology space
    python benchmarks/attack_pairs.py --seed 50791 --scenario 1 --step 157 --lines        # lines switched off
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from evaluation.inputs import UserError, check_seeds  # noqa: E402
from submission.loader import make_agent  # noqa: E402
from submission.pipeline import next_dispatch  # noqa: E402
from submission.rules import table_label, table_rows  # noqa: E402
from submission.screen import Screen  # noqa: E402
from training.remedies import finite, topology_space  # noqa: E402
from training.scenarios import make_env  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_neurips_2020_track1", help="dataset (default: %(default)s)")
    p.add_argument("--submission", default=str(ROOT / "submission"), help="submission folder (default: the repo's)")
    p.add_argument("--seed", type=int, help="env and agent seed of the episode (evaluation: 0-99)")
    p.add_argument("--scenario", help="time series id or name (evaluate.py: episode index mod 2)")
    p.add_argument("--step", type=int, help="replay the agent up to this step, then screen")
    p.add_argument("--contingency", help="judge every candidate after also losing this line (before an attack)")
    p.add_argument("--lost", nargs="+", type=Path, help="evaluate.py --json files: every lost episode in them")
    p.add_argument("--within", type=int, default=12, help="--lost: the attack began this close to the end")
    p.add_argument("--quiet-rho", type=float, default=0.95, help="--contingency: the grid itself stays below this")
    p.add_argument("--firsts", type=int, default=40, help="best singles that open a pair (default: %(default)s)")
    p.add_argument("--show", type=int, default=5, help="best singles and pairs printed (default: %(default)s)")
    p.add_argument("--space", type=int, metavar="SAMPLE", help="one episode: also every unitary topology of the "
                   "grid, at most SAMPLE per substation (training.remedies' draw), not only the table's")  # fmt: skip
    p.add_argument("--lines", action="store_true", help="one episode: also every line switched off, alone and with "
                   "each table row (for the --firsts best lines)")  # fmt: skip
    args = p.parse_args(argv)
    if args.lost is None and (args.seed is None or args.scenario is None or args.step is None):
        p.error("give --seed, --scenario and --step (one episode), or --lost FILES")
    return args


def scenario_id(value: str) -> int | str:
    return int(value) if value.isdigit() else value


def screening_agent(env_name: str, submission: str, seeds: list[int]):
    """(env, agent) for replays: the seeds checked, the agent without its act time limit (decisions by work alone:
    every replay of an episode plays it the same way), its screen required."""
    try:
        check_seeds(seeds)
    except UserError as exc:
        raise SystemExit(f"seeds: {exc}") from None
    env = make_env(env_name)
    agent = make_agent(env, submission)
    agent.evaluate.budget.max_ms = None
    if agent.screen is None:
        raise SystemExit("the screen is off or lightsim2grid is unusable: nothing to screen with")
    return env, agent


def start(env, agent, seed: int, scenario: int | str):
    """The episode's first observation, env and agent seeded as grid2op's Runner seeds them."""
    obs = env.reset(seed=seed, options={"time serie id": scenario})
    agent.seed(seed)
    agent.reset(obs)
    return obs


def replay(env, agent, seed: int, scenario: int | str, step: int):
    """The observation at ``step`` of the episode, played by ``agent`` as grid2op's Runner plays it."""
    obs, reward, done = start(env, agent, seed, scenario), 0.0, False
    for t in range(step):
        obs, reward, done, _ = env.step(agent.act(obs, reward, done))
        if done:
            raise SystemExit(f"the episode ended at step {t + 1}, before step {step}")
    return obs


def attacks(env, agent, seed: int, scenario: int | str) -> tuple[int, list[tuple[int, str]]]:
    """(the step the episode ends, [(first step of an attack, line)]) of the agent's whole episode."""
    obs, reward, done, found, running = start(env, agent, seed, scenario), 0.0, False, [], None
    while not done:
        obs, reward, done, info = env.step(agent.act(obs, reward, done))
        attacked = info.get("opponent_attack_line")
        line = None if attacked is None or not np.any(attacked) else str(env.name_line[int(np.argmax(attacked))])
        if line is not None and line != running:
            found.append((int(obs.current_step), line))
        running = line
    return int(obs.current_step), found


@dataclass
class Best:
    """What the screen says of one step's candidates: do-nothing, the best single, the best pair."""

    do_nothing: float
    single: tuple[str, float]
    pair: tuple[str, float]
    n_singles: int
    n_pairs: int
    pairs_below: tuple[int, int]  # pairs below 1.0 and below 1.1


def _lost(env, contingency: str | None) -> list[int]:
    """The line ``--contingency`` names, as the screen's contingency list (empty without one)."""
    return [] if contingency is None else [int(np.flatnonzero(env.name_line == contingency)[0])]


def judged(result, lines: list[int], quiet_rho: float) -> np.ndarray:
    """Each screened row's max rho (with ``lines``: after also losing the first, for the rows that keep the grid
    itself below ``quiet_rho``, inf for the others); inf where the screen found none."""
    value = result.risk if not lines else np.where(result.risk < quiet_rho, result.contingency_risk[:, 0], np.inf)
    return finite(value)


def screen_step(agent, env, obs, contingency: str | None, quiet_rho: float, firsts: int) -> tuple[Best, list]:
    """The best single table action and pair at ``obs`` (with ``contingency``: judged after also losing that
    line, among those that keep the grid itself below ``quiet_rho``), and every pair ranked, best first."""
    lines = _lost(env, contingency)
    nd = next_dispatch(obs, env.action_space({}))

    def risk(actions: list) -> np.ndarray:
        return judged(agent.screen.score(obs, actions, contingencies=lines, next_dispatch=nd), lines, quiet_rho)

    found = list(table_rows(obs, agent.table, np.arange(len(agent.table)), env.action_space))
    labels, actions = [table_label(index) for index, _ in found], [action for _, action in found]
    single, do_nothing = risk(actions), float(risk([env.action_space({})])[0])
    order = np.argsort(single, kind="stable")
    subs = [int(agent.table.sub_ids[index]) for index, _ in found]  # one substation each
    pairs, names = [], []
    for i in order[:firsts]:
        for j in range(len(actions)):
            if subs[i] != subs[j] and np.isfinite(single[i]):
                pairs.append(actions[i] + actions[j])
                names.append(f"{labels[i]} then {labels[j]}")
    pair = risk(pairs) if pairs else np.full(0, np.inf)
    k = int(np.argmin(pair)) if pair.size else -1
    best = Best(
        do_nothing, (labels[order[0]], float(single[order[0]])) if actions else ("-", np.inf),
        (names[k], float(pair[k])) if k >= 0 else ("-", np.inf), len(actions), len(pairs),
        (int((pair < 1.0).sum()), int((pair < 1.1).sum())),
    )  # fmt: skip
    return best, sorted(zip(names, pair.tolist(), strict=True), key=lambda x: x[1])


def space_step(env, obs, contingency: str | None, quiet_rho: float, sample: int) -> list[tuple[int, float]]:
    """(substation, max rho) of the best topology of each substation in the whole unitary space at ``obs`` (at
    most ``sample`` per substation), judged as :func:`screen_step` judges the table's, best first."""
    space, subs = topology_space(env.action_space, env.n_sub, sample, 10000)
    screen = Screen.build(env.action_space, space, env.parameters)
    lines = _lost(env, contingency)
    nd = next_dispatch(obs, env.action_space({}))
    value = judged(screen.score(obs, space, list(range(len(space))), contingencies=lines, next_dispatch=nd),
                   lines, quiet_rho)  # fmt: skip
    best = {int(sub): float(value[subs == sub].min()) for sub in np.unique(subs)}
    return sorted(best.items(), key=lambda x: x[1])


def line_step(agent, env, obs, contingency: str | None, quiet_rho: float, firsts: int) -> tuple[list, list]:
    """Every connected line switched off at ``obs`` (max rho, judged as :func:`screen_step` judges the table's),
    best first; and for the ``firsts`` best of them, the best table row played with it (one line and one
    substation in one action, as the rules allow), best first."""
    lines = _lost(env, contingency)
    nd = next_dispatch(obs, env.action_space({}))
    off = [int(k) for k in np.flatnonzero(obs.line_status) if k not in lines]
    actions = [env.action_space({"set_line_status": [(k, -1)]}) for k in off]
    screen = Screen.build(env.action_space, actions, env.parameters)
    value = judged(screen.score(obs, actions, list(range(len(actions))), contingencies=lines, next_dispatch=nd),
                   lines, quiet_rho)  # fmt: skip
    order = np.argsort(value, kind="stable")
    rows = list(table_rows(obs, agent.table, np.arange(len(agent.table)), env.action_space))
    with_row = []
    for i in order[:firsts]:
        k, name = off[i], env.name_line[off[i]]
        ends = [env.line_or_pos_topo_vect[k], env.line_ex_pos_topo_vect[k]]
        apart = [(index, action) for index, action in rows if not np.asarray(action.set_bus)[ends].any()]
        both = [actions[i] + action for _, action in apart]
        risk = judged(agent.screen.score(obs, both, contingencies=lines, next_dispatch=nd), lines, quiet_rho)
        if risk.size:  # (a row that sets the line's own ends would reconnect it: left out)
            best = int(np.argmin(risk))
            with_row.append((f"{name} off + {table_label(apart[best][0])}", float(risk[best])))
    singles = [(str(env.name_line[off[i]]), float(value[i])) for i in order]
    return singles, sorted(with_row, key=lambda x: x[1])


def one_episode(args: argparse.Namespace, env, agent) -> None:
    obs = replay(env, agent, args.seed, scenario_id(args.scenario), args.step)
    over = np.flatnonzero(obs.rho > 1.0)
    print(f"step {args.step}: max rho {obs.rho.max():.3f}; over 1: " + ", ".join(
        f"{env.name_line[i]} {obs.rho[i]:.3f}" for i in over))  # fmt: skip
    best, pairs = screen_step(agent, env, obs, args.contingency, args.quiet_rho, args.firsts)
    what = "" if args.contingency is None else f" after losing {args.contingency} (the grid itself < {args.quiet_rho})"
    print(f"do-nothing{what} {best.do_nothing:.3f}; {best.n_singles} table actions, best: "
          f"{best.single[0]} {best.single[1]:.3f}")  # fmt: skip
    print(f"{best.n_pairs} pairs, best: " + ", ".join(f"{name} {value:.3f}" for name, value in pairs[: args.show]))
    print(f"pairs below 1.0: {best.pairs_below[0]}, below 1.1: {best.pairs_below[1]}")
    if args.space:
        found = space_step(env, obs, args.contingency, args.quiet_rho, args.space)
        print(f"the whole unitary space (at most {args.space} a substation), best per substation: " + ", ".join(
            f"sub {sub} {value:.3f}" for sub, value in found[: args.show]))  # fmt: skip
    if args.lines:
        singles, with_row = line_step(agent, env, obs, args.contingency, args.quiet_rho, args.firsts)
        print("one line switched off, best: " + ", ".join(f"{n} {v:.3f}" for n, v in singles[: args.show]))
        print("with a table row, best: " + ", ".join(f"{n} {v:.3f}" for n, v in with_row[: args.show]))


def lost_episodes(paths: list[Path]) -> list[dict]:
    """The episodes of ``evaluate.py --json`` files that ended before their last step."""
    lost = []
    for path in paths:
        try:
            episodes = json.loads(path.read_text())["episodes"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SystemExit(f"{path}: not an evaluate.py --json file ({exc!r})") from None
        lost += [e for e in episodes if e["steps"] < e["total_steps"]]
    return lost


def all_lost(args: argparse.Namespace, env, agent, lost: list[dict]) -> None:
    print("| seed | scenario | steps (do-nothing) | attack (step) | prepared: do-nothing, best single, best pair"
          " | after the attack: do-nothing, best single, best pair |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    summary: list[tuple[float, float]] = []
    for episode in lost:
        seed, scenario = int(episode["seed"]), episode["scenario"]
        end, found = attacks(env, agent, seed, scenario)
        near = [(step, line) for step, line in found if end - step <= args.within]
        head = f"| {seed} | {scenario} | {end} ({episode['do_nothing_steps']}) |"
        if not near or near[-1][0] < 1:
            print(f"{head} none within {args.within} steps | | |", flush=True)
            continue
        step, line = near[-1]
        obs = replay(env, agent, seed, scenario, step - 1)
        before, _ = screen_step(agent, env, obs, line, args.quiet_rho, args.firsts)
        obs, *_ = env.step(agent.act(obs, 0.0, False))
        after, _ = screen_step(agent, env, obs, None, args.quiet_rho, args.firsts)
        summary.append((before.pair[1], after.pair[1]))
        print(f"{head} {line} ({step}) | {before.do_nothing:.3f}, {before.single[1]:.3f}, {before.pair[1]:.3f} | "
              f"{after.do_nothing:.3f}, {after.single[1]:.3f}, {after.pair[1]:.3f} |", flush=True)  # fmt: skip
    if summary:
        prepared, corrected = np.array(summary).T
        print(f"\n{len(summary)} episodes lost within {args.within} steps of an attack; the best pair leaves max rho"
              f" >= 1.0 prepared in {int((prepared >= 1.0).sum())}, after the attack in"
              f" {int((corrected >= 1.0).sum())}, both in {int(((prepared >= 1.0) & (corrected >= 1.0)).sum())};"
              f" >= 1.1 both in {int(((prepared >= 1.1) & (corrected >= 1.1)).sum())}")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    lost = None if args.lost is None else lost_episodes(args.lost)
    seeds = [args.seed] if lost is None else [int(e["seed"]) for e in lost]
    env, agent = screening_agent(args.env, args.submission, seeds)
    if args.contingency is not None and args.contingency not in set(env.name_line):
        raise SystemExit(f"--contingency {args.contingency}: no such line in {args.env}")
    if lost is None:
        one_episode(args, env, agent)
    else:
        all_lost(args, env, agent, lost)


if __name__ == "__main__":
    main()
