"""The l2rpn-baselines entry point: ``evaluate(env, load_path, logs_path, nb_episode, ...)``."""

from __future__ import annotations

import warnings
from contextlib import ExitStack
from typing import Any

from .loading import build_agent, import_submission, submission_dir


def evaluate(
    env: Any,
    load_path: str = ".",
    logs_path: str | None = None,
    nb_episode: int = 1,
    nb_process: int = 1,
    max_steps: int = -1,
    verbose: bool = False,
    save_gif: bool = False,
    **kwargs: Any,
) -> list:
    """Run the submission at ``load_path`` (folder or zip) on ``env`` with grid2op's Runner, seeds 0..nb_episode-1.

    Logs go to ``logs_path`` when given. Returns the Runner's results, one
    ``(chronics id, chronics name, cumulative reward, steps played, episode length)`` per episode.
    ``kwargs`` may hold ``k`` (override the config's K); other keys are ignored with a warning.
    """
    from grid2op.Runner import Runner

    if save_gif:
        warnings.warn(
            "save_gif is not supported here (it needs grid2op's plotting extras); no gif is written", stacklevel=2
        )
    unknown = set(kwargs) - {"k"}
    if unknown:
        warnings.warn(f"evaluate() ignores the arguments {sorted(unknown)}", stacklevel=2)
    seeds = list(range(nb_episode))
    with ExitStack() as stack:
        path = submission_dir(load_path, stack)
        agent = build_agent(import_submission(path), env, path, kwargs.get("k"))
        runner = Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent)
        results = runner.run(
            nb_episode=nb_episode,
            nb_process=nb_process,
            path_save=logs_path,
            max_iter=max_steps,
            env_seeds=seeds,
            agent_seeds=seeds,
            pbar=verbose,
        )
    if verbose:
        for _, name, reward, played, total, *_ in results:
            print(f"scenario {name}: {played}/{total} steps, cumulative reward {reward:.1f}")
    return results
