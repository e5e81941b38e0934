"""Scoring with grid2op's ``ScoreL2RPN2020`` on a private copy of the environment, next to do-nothing.

That class caches its do-nothing statistics inside the environment folder and never checks which seeds produced
them, so every round scores a fresh copy: the baseline is always recomputed on exactly the seeds asked for, and
grid2op's own (bundled) folders are never written to. Episode ``i`` of a scoring run plays the ``i``-th scenario
and grid2op names episode logs by scenario, so seeds are scored in rounds of at most one seed per scenario.

With a logs folder, every episode is kept in grid2op's format (``EpisodeData.from_disk`` reads it back), one
folder per seed, each holding one agent folder per player (the layout grid2viz reads; not tried with it here)::

    DIR/[MIX/]seed_S/submission/<scenario>/...   the Runner's files of the scored episode (ScoreL2RPN2020.get)
    DIR/[MIX/]seed_S/do-nothing/<scenario>/...   do-nothing on the same env seed, played again by a Runner
    DIR/[MIX/]seed_S/agent_steps.json            the agent's own record of every step (recording.write_steps)
    DIR/[MIX/]seed_S/timeline.png                drawn afterwards from these files (episodes.py, plots.py)

grid2op strips the episodes it keeps for its statistics (no actions, no attacks), which is why do-nothing is
played a second time for the logs; the test suite checks that both runs last the same number of steps.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from grid2op.Agent import DoNothingAgent
from grid2op.Episode import EpisodeData
from grid2op.Runner import Runner
from grid2op.utils import ScoreL2RPN2020
from tqdm import tqdm

from .inputs import make_env, private_env
from .loading import build_agent
from .recording import RecordingAgent, episode_stats, write_steps

AGENTS = ("submission", "do-nothing")  # the two agent folders of every seed's logs
SPACE_FILES = (EpisodeData.ACTION_SPACE, EpisodeData.OBS_SPACE, EpisodeData.ENV_MODIF_SPACE)
SPACE_FILES += (EpisodeData.ATTACK_SPACE_FILE,)
STEPS_FILE = "agent_steps.json"


@dataclass
class Submission:
    """The imported submission package, its folder, and the K override (None: the config's)."""

    module: ModuleType
    path: Path
    k: int | None = None


def score_section(
    mix: str | None,
    source: Path,
    seeds: list[int],
    submissions: list[Submission],
    max_step: int,
    bar: tqdm,
    logs: Path | None = None,
) -> list[list[dict]]:
    """Every seed on one environment (or mix), in rounds of at most one seed per scenario: each submission's
    episodes, in the order of ``submissions``, all scored against one do-nothing baseline per round."""
    probe = make_env(source)
    try:
        n_scenarios = len(probe.chronics_handler.available_chronics())
    finally:
        probe.close()
    section_logs = None if logs is None else (logs / mix if mix else logs)
    episodes: list[list[dict]] = [[] for _ in submissions]
    for start in range(0, len(seeds), n_scenarios):
        with tempfile.TemporaryDirectory(prefix="sas_eval_") as tmp:
            env = private_env(source, Path(tmp))
            try:
                rounds = score_round(env, seeds[start : start + n_scenarios], submissions, max_step, bar, section_logs)
            finally:
                env.close()
        for mine, scored in zip(episodes, rounds, strict=True):
            mine += scored
    for episode in (e for mine in episodes for e in mine):
        episode["mix"] = mix
    return episodes


def score_round(
    env: Any, seeds: list[int], submissions: list[Submission], max_step: int, bar: tqdm, logs: Path | None = None
) -> list[list[dict]]:
    """Do-nothing, then each submission, on the same seeds (episode ``i`` plays scenario ``i``): one baseline for
    all of them (``ScoreL2RPN2020`` plays each agent on the episodes it computed do-nothing's statistics on).
    ``logs`` only with one submission (``score_and_report`` refuses more)."""
    # build the agents first: a submission without a model for this grid fails before the baseline is paid for
    agents = [RecordingAgent(build_agent(s.module, env, s.path, s.k)) for s in submissions]
    bar.set_postfix_str("do-nothing baseline")
    score = ScoreL2RPN2020(
        env,
        nb_scenario=len(seeds),
        env_seeds=seeds,
        agent_seeds=seeds,
        max_step=max_step,
        add_nb_highres_sim=True,
        verbose=0,
    )
    dn_meta = score.stat_dn.get_metadata()
    scored = [_score_agent(env, score, seeds, agent, dn_meta, max_step, bar, logs) for agent in agents]
    dn_act_ms = do_nothing_act_ms(env)
    for record in (r for records in scored for r in records):
        record["do_nothing_act_ms"] = dn_act_ms
    return scored


def _score_agent(
    env: Any,
    score: ScoreL2RPN2020,
    seeds: list[int],
    agent: RecordingAgent,
    dn_meta: dict,
    max_step: int,
    bar: tqdm,
    logs: Path | None,
) -> list[dict]:
    """One submission's episodes against the round's do-nothing statistics."""
    bar.set_postfix_str("submission")
    with tempfile.TemporaryDirectory(prefix="sas_runner_") as raw:
        path_save = None if logs is None else Path(raw) / AGENTS[0]
        scores, survived, totals, highres = score.get(agent, path_save=path_save and str(path_save), nb_process=1)
        if len(agent.episodes) != len(seeds):
            raise RuntimeError(f"recorded {len(agent.episodes)} episodes for {len(seeds)} seeds")
        if logs is not None:
            bar.set_postfix_str("do-nothing logs")
            play_do_nothing(env, seeds, max_step, Path(raw) / AGENTS[1])
        bar.update(len(seeds))
        records = []
        for i, seed in enumerate(seeds):
            record = {"scenario": str(dn_meta[str(i)]["scenario_name"]), "seed": seed, "score": float(scores[i])}
            record |= {"steps": int(survived[i]), "total_steps": int(totals[i])}
            # the do-nothing statistics store one observation per step plus the initial one
            record["do_nothing_steps"] = int(dn_meta[str(i)]["nb_step"]) - 1
            record |= episode_stats(agent.episodes[i], int(highres[i]))
            record |= {"do_nothing_act_ms": None, "logs": None}  # do-nothing's timing: score_round's
            if logs is not None:
                record["logs"] = str(keep_logs(Path(raw), record, logs / f"seed_{seed}", agent.episodes[i]))
            records.append(record)
    return records


def play_do_nothing(env: Any, seeds: list[int], max_step: int, path_save: Path) -> None:
    """Do-nothing's episodes in grid2op's format, played by a Runner exactly as ScoreL2RPN2020 plays them."""
    runner = Runner(**env.get_params_for_runner(), agentClass=DoNothingAgent)
    runner.run(nb_episode=len(seeds), path_save=str(path_save), max_iter=max_step, env_seeds=seeds, agent_seeds=seeds)


def keep_logs(raw: Path, record: dict, folder: Path, recorded: dict) -> Path:
    """Move one seed's episodes out of the Runner folders ``raw/<agent>`` into ``folder``; write its steps."""
    for agent in AGENTS:
        target = folder / agent
        if target.exists():
            shutil.rmtree(target)  # an earlier run into the same folder
        target.mkdir(parents=True)
        shutil.move(raw / agent / record["scenario"], target / record["scenario"])
        for name in SPACE_FILES:
            shutil.copy2(raw / agent / name, target / name)
    header = {key: record[key] for key in ("scenario", "seed", "steps", "total_steps", "n_simulate")}
    write_steps(folder / STEPS_FILE, header, recorded)
    return folder


def do_nothing_act_ms(env: Any, repeats: int = 200) -> float:
    """Median act() time of grid2op's DoNothingAgent (it never simulates: 0 simulate calls per step)."""
    agent, obs = DoNothingAgent(env.action_space), env.reset(seed=0)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        agent.act(obs, 0.0, False)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000.0)
