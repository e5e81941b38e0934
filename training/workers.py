"""Rollout workers for ES (paper section 4.3, Algorithm 1's inner loop): the shipped agent plays whole episodes.

A ``RolloutWorker`` holds one environment and the very ``SASAgent`` that ships: ``submission.loader.load_agent`` on
the model folder, with the env's parameters, and the folder's ``config.json`` as it is (K, redispatch, screen, …)
unless the learner passes explicit ``overrides`` (recorded in the checkpoint and exported: what ships is what was
trained). Only the agent's ``policy`` is swapped, for an ``MLPPolicy`` at θ ± σε. Each task is a pure function of
its inputs: ``evaluate_pair(θ, i, σ, spec)`` plays the *same* episode at θ + σε_i and θ − σε_i (mirrored sampling,
common random numbers), ``evaluate_theta(θ, spec)`` plays it at θ. So a retried or re-submitted task gives the same
numbers, whichever worker runs it. For that the rollouts play without the agent's one dependence on the wall clock,
its act budget ``max_ms_per_step`` (a step that outran it would end its search early, so a loaded machine could
change a decision and a return); its call limits stay. Each worker counts the agent steps that took longer than
that budget (``speed()["over_budget_steps"]``; ``log.csv`` has them per iteration): where the shipped agent would
have stopped its search early.

Fitness, stated once (ES maximises it): the episode return

    R = Σ_t (1 − (losses_t + redispatch_t) / load_t),   losses_t = Σ obs.gen_p − Σ obs.load_p,
                                                       redispatch_t = Σ |obs.actual_dispatch|,

summed over the steps the agent survived after taking over (nothing is counted for the step that ends in a game
over, nor after, nor for the do-nothing prefix of a critical-moment episode, see ``training/episodes.py``). It is
survival time, discounted by the two cost terms of the L2RPN score (Joule losses and redispatch, in MW at the same
marginal price).

The pools that run them, in-process or on Ray, are ``training/pools.py``'s.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from submission.config import validate_config
from submission.loader import load_agent, read_config
from submission.policy import MLPPolicy
from submission.threat import Opponent
from training.episodes import EpisodeSpec, first_critical_step, reset
from training.es import SharedNoiseTable
from training.maintenance import make_drawn_env
from training.model import flat_to_params
from training.scenarios import make_env, mixes

#: config keys that describe the policy network, which ES itself sets (θ): the rollouts ignore them, the export
#: writes them, and a resume does not compare them.
POLICY_KEYS = ("policy", "weights", "hidden")


def rollout_config(model_dir: str | Path, overrides: dict | None = None) -> dict:
    """The config the rollouts play: the folder's ``config.json`` as written, ``overrides`` on top, checked.

    The export writes this very dict (plus the learned policy's keys) back as ``config.json``.
    """
    config = {**read_config(Path(model_dir)), **(overrides or {})}
    validate_config(config, f"{Path(model_dir) / 'config.json'} with overrides {overrides}")
    return config


def scenario_counts(env: Any) -> dict[str | None, tuple[int, int]]:
    """Mix name -> (number of time series, length of the current one in steps), to draw ``EpisodeSpec`` from."""
    out = {}
    for name, e in mixes(env).items():
        out[name] = (len(e.chronics_handler.real_data.subpaths), int(e.chronics_handler.max_timestep()))
    return out


def cost_fraction(obs: Any) -> float:
    """``(losses + |redispatch|) / load`` of one observation, the two cost terms of the L2RPN score (both in MW
    at the same marginal price); 0 when the load is 0 (e.g. the observation of a game over)."""
    load = float(np.sum(obs.load_p))
    if load <= 0:
        return 0.0
    redispatch = float(np.sum(np.abs(getattr(obs, "actual_dispatch", 0.0))))
    return (float(np.sum(obs.gen_p)) - load + redispatch) / load


class RolloutWorker:
    """An env plus the shipped SAS agent with an MLP policy; plays episodes for given parameters."""

    def __init__(
        self,
        env_name: str,
        model_dir: str | Path,
        template: dict[str, np.ndarray],
        noise: SharedNoiseTable | np.ndarray,
        noise_seed: int = -1,
        overrides: dict | None = None,
        maintenance_meta: dict | None = None,
    ) -> None:
        """
        Args:
            env_name: grid2op env to make (``training.scenarios.make_env``); a multimix env picks a mix per spec.
            model_dir: the model folder whose config and action table the agent is built from, as they ship.
            template: submission-layout arrays (``mean``, ``std``, ``W0`` … ``b3``) fixing the layer shapes and
                the normalisation; θ replaces only the layers.
            noise: the learner's shared noise table, or its array (a Ray actor gets it from the object store).
            noise_seed: the seed the array was built from, when ``noise`` is an array (recorded only).
            overrides: config keys that replace the folder's for these rollouts (explicit flags of the learner).
            maintenance_meta: ``training.maintenance.load_meta``'s: a spec with ``drawn`` set plays on a second
                env of the dataset whose resets draw their maintenance plan from the seed.
        """
        self.env = make_env(env_name)
        self.envs = mixes(self.env)
        self.drawn_env = None if maintenance_meta is None else make_drawn_env(env_name, maintenance_meta)
        self.drawn_envs = None if self.drawn_env is None else mixes(self.drawn_env)
        first = next(iter(self.envs.values()))
        self.config = rollout_config(model_dir, overrides)
        opponent = Opponent.from_env(first)  # the rollouts play the shipped agent, its guard included
        params = first.parameters
        self.agent = load_agent(first.action_space, model_dir, overrides, parameters=params, opponent=opponent)
        self.budget_ms = self.agent.evaluate.budget.max_ms  # the shipped budget, only counted against here
        self.agent.evaluate.budget.max_ms = None  # a pure function of the task, whatever the machine's load
        self.template = {k: np.asarray(v) for k, v in template.items()}
        self.policy = MLPPolicy(self.template, self.config["features"])
        if self.policy.n_actions != len(self.agent.table):
            raise ValueError(f"template scores {self.policy.n_actions} actions; the table has {len(self.agent.table)}")
        self.agent.policy = self.policy
        is_table = isinstance(noise, SharedNoiseTable)
        self.noise = noise if is_table else SharedNoiseTable.wrap(np.asarray(noise), noise_seed)
        self.env_steps = 0
        self.rollout_s = 0.0
        self.over_budget_steps = 0

    def _env(self, spec: EpisodeSpec) -> Any:
        """The env (of ``spec``'s mix) that plays ``spec``: with drawn maintenance when the spec asks for it."""
        if not spec.drawn:
            return self.envs[spec.mix]
        if self.drawn_envs is None:
            raise ValueError("an episode with drawn maintenance, but the worker was given no maintenance meta")
        return self.drawn_envs[spec.mix]

    def _set(self, theta: np.ndarray) -> None:
        self.policy.set_params(flat_to_params(np.asarray(theta, dtype=np.float32), self.template))

    def play(self, spec: EpisodeSpec) -> tuple[float, int]:
        """Play one episode with the current parameters: do-nothing for ``spec.warmup`` steps, then the agent;
        (return over the agent's steps as in the module docstring, steps the agent survived)."""
        spec = EpisodeSpec(*spec)
        env, start = self._env(spec), time.perf_counter()
        obs, do_nothing, done = reset(env, spec), env.action_space({}), False
        for _ in range(spec.warmup):
            obs, _, done, _ = env.step(do_nothing)
            self.env_steps += 1
            if done:  # the series ended during the hand-over prefix: nothing for the agent to play
                self.rollout_s += time.perf_counter() - start
                return 0.0, 0
        horizon = env.max_episode_duration() - spec.warmup
        self.agent.reset(obs)
        total, steps, reward = 0.0, 0, 0.0
        while not done:
            obs, reward, done, info = env.step(self.agent.act(obs, reward, done))
            self.env_steps += 1
            if done and steps + 1 < horizon and info.get("exception"):
                break  # game over: this step earns nothing
            steps += 1
            total += 1.0 - cost_fraction(obs)
        self.rollout_s += time.perf_counter() - start
        if self.budget_ms is not None:
            self.over_budget_steps += sum(s * 1000.0 > self.budget_ms for s in self.agent.act_seconds)
        return total, steps

    def playable(self, spec: EpisodeSpec) -> bool:
        """Whether do-nothing survives ``spec``'s prefix (its ``warmup`` steps), so that the agent plays at all."""
        spec = EpisodeSpec(*spec)
        env = self._env(spec)
        reset(env, spec)
        do_nothing = env.action_space({})
        for _ in range(spec.warmup):
            if env.step(do_nothing)[2]:
                return False
        return True

    def critical_moment(self, spec: EpisodeSpec, scan: int) -> int | None:
        """``training.episodes.first_critical_step`` of ``spec`` at the agent's threshold (do-nothing only)."""
        spec = EpisodeSpec(*spec)
        return first_critical_step(self._env(spec), spec, float(self.config["rho_threshold"]), int(scan))

    def evaluate_pair(
        self, theta: np.ndarray, index: int, sigma: float, spec: EpisodeSpec
    ) -> tuple[int, float, float, int]:
        """Returns of θ ± σε at noise ``index`` on ``spec``: ``(index, return of θ+σε, of θ−σε, env steps of both)``."""
        r_pos, n_pos = self.evaluate_side(theta, index, 1, sigma, spec)
        r_neg, n_neg = self.evaluate_side(theta, index, -1, sigma, spec)
        return int(index), r_pos, r_neg, n_pos + n_neg

    def evaluate_side(self, theta: np.ndarray, index: int, sign: int, sigma: float, spec: EpisodeSpec):
        """One half of a mirrored pair: (return, steps survived) of θ + sign·σε at noise ``index`` on ``spec``."""
        theta = np.asarray(theta, dtype=np.float32)
        eps = self.noise.get(int(index), theta.size)
        self._set(theta + np.float32(sign) * np.float32(sigma) * eps)
        return self.play(EpisodeSpec(*spec))

    def evaluate_theta(self, theta: np.ndarray, spec: EpisodeSpec) -> tuple[float, int]:
        """Return and survived steps of the unperturbed θ on ``spec`` (validation)."""
        self._set(theta)
        return self.play(EpisodeSpec(*spec))

    def info(self) -> dict[str, Any]:
        """What this worker plays with: the rollout config, its process and where its noise table lives."""
        noise = self.noise.noise
        shared = not (noise.flags.writeable or noise.flags.owndata)  # a read-only view: mapped, not built here
        return {"config": self.config, "pid": os.getpid(), "noise_size": self.noise.size, "noise_mapped": shared}

    def speed(self) -> dict[str, float]:
        """Env steps played, seconds spent inside rollouts and agent steps over the shipped act budget since the
        worker was built (or last reset)."""
        return {"env_steps": self.env_steps, "rollout_s": self.rollout_s, "over_budget_steps": self.over_budget_steps}

    def reset_speed(self) -> None:
        self.env_steps, self.rollout_s, self.over_budget_steps = 0, 0.0, 0
