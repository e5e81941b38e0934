"""Rollout workers for ES (paper section 4.3, Algorithm 1's inner loop): the shipped agent plays whole episodes.

A ``RolloutWorker`` holds one environment and the very ``SASAgent`` that ships (``submission.loader.load_agent``
with ``policy="table-order"`` and the training K), whose ``policy`` is then swapped for an ``MLPPolicy``. For each
noise index ``i`` it sets the policy to ``θ + σε_i`` and ``θ − σε_i`` (mirrored sampling) and plays the *same*
episode with both (common random numbers). Noise comes from a ``SharedNoiseTable`` rebuilt in the worker from
``(size, seed)``: the learner sends indices, never vectors.

Fitness, stated once (ES maximises it): the episode return

    R = Σ_t (1 − losses_t / load_t),   losses_t = Σ obs.gen_p − Σ obs.load_p,

summed over the steps the agent survived (nothing is counted for the step that ends in a game over, nor after).
It is survival time, discounted by the Joule-loss term of the L2RPN operation cost.

``RayPool`` runs one ``ray.remote(RolloutWorker)`` actor per CPU; ``LocalPool`` runs one worker in-process
(``--workers 0``). Both split the pairs into contiguous chunks and return results in pair order, so the learner
is deterministic whatever the number of workers.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from submission.loader import load_agent, read_config
from submission.policy import MLPPolicy
from training.es import SharedNoiseTable
from training.model import flat_to_params
from training.scenarios import make_env, mixes

#: ES learns the ranking of the topology search (the paper's SAS). The additions around it that do not rank table
#: actions stay off in training rollouts, whatever the model's config.json says: they would blur the fitness of
#: the ranking, and shipped weights must not change when one of them is switched on after training.
SEARCH_ONLY = {"redispatch": False, "widen_when_lost": False}


class EpisodeSpec(NamedTuple):
    """One training or validation episode; both members of a mirrored pair play the same spec."""

    scenario: int  # index of the time series ("time serie id") within its mix
    seed: int  # env seed (>= 10000: training; >= 50000: validation)
    start: int  # steps of the time series skipped before the episode starts ("init ts")
    max_steps: int  # episode length cap ("max step")
    mix: str | None = None  # mix name for a multimix env, None for a plain env


def scenario_counts(env: Any) -> dict[str | None, tuple[int, int]]:
    """Mix name -> (number of time series, length of the current one in steps), to draw ``EpisodeSpec`` from."""
    out = {}
    for name, e in mixes(env).items():
        out[name] = (len(e.chronics_handler.real_data.subpaths), int(e.chronics_handler.max_timestep()))
    return out


def loss_fraction(obs: Any) -> float:
    """``losses / load`` of one observation (0 when the load is 0, e.g. the observation of a game over)."""
    load = float(np.sum(obs.load_p))
    return (float(np.sum(obs.gen_p)) - load) / load if load > 0 else 0.0


class RolloutWorker:
    """An env plus the shipped SAS agent with an MLP policy; plays episodes for given parameters."""

    def __init__(
        self,
        env_name: str,
        model_dir: str | Path,
        template: dict[str, np.ndarray],
        train_k: int,
        noise_size: int,
        noise_seed: int,
    ) -> None:
        """
        Args:
            env_name: grid2op env to make (``training.scenarios.make_env``); a multimix env picks a mix per spec.
            model_dir: the model folder whose config and action table the agent is built from.
            template: submission-layout arrays (``mean``, ``std``, ``W0`` … ``b3``) fixing the layer shapes and
                the normalisation; θ replaces only the layers.
            train_k: K of the agent during training (candidates simulated per search).
            noise_size, noise_seed: the shared noise table, identical to the learner's.
        """
        self.env = make_env(env_name)
        self.envs = mixes(self.env)
        config = read_config(Path(model_dir))
        first = next(iter(self.envs.values()))
        overrides = {**SEARCH_ONLY, "k": train_k, "policy": "table-order"}
        self.agent = load_agent(first.action_space, model_dir, overrides=overrides)
        self.template = {k: np.asarray(v) for k, v in template.items()}
        self.policy = MLPPolicy(self.template, config["features"])
        if self.policy.n_actions != len(self.agent.table):
            raise ValueError(f"template scores {self.policy.n_actions} actions; the table has {len(self.agent.table)}")
        self.agent.policy = self.policy
        self.noise = SharedNoiseTable(noise_size, noise_seed)
        self.env_steps = 0
        self.rollout_s = 0.0

    def _set(self, theta: np.ndarray) -> None:
        self.policy.set_params(flat_to_params(np.asarray(theta, dtype=np.float32), self.template))

    def play(self, spec: EpisodeSpec) -> tuple[float, int]:
        """Play one episode with the current parameters; (return as in the module docstring, survived steps)."""
        env = self.envs[spec.mix]
        options: dict[str, Any] = {"time serie id": int(spec.scenario), "max step": int(spec.max_steps)}
        if spec.start > 0:
            options["init ts"] = int(spec.start)
        start = time.perf_counter()
        obs = env.reset(seed=int(spec.seed), options=options)
        horizon = env.max_episode_duration()
        self.agent.reset(obs)
        total, steps, reward, done = 0.0, 0, 0.0, False
        while not done:
            obs, reward, done, info = env.step(self.agent.act(obs, reward, done))
            self.env_steps += 1
            if done and steps + 1 < horizon and info.get("exception"):
                break  # game over: this step earns nothing
            steps += 1
            total += 1.0 - loss_fraction(obs)
        self.rollout_s += time.perf_counter() - start
        return total, steps

    def evaluate(
        self, theta: np.ndarray, noise_indices: list[int], sigma: float, episode_specs: list[EpisodeSpec]
    ) -> list[tuple[int, float, float, int]]:
        """For each pair ``j``: returns of θ ± σε at ``noise_indices[j]`` on ``episode_specs[j]``.

        Returns ``(noise index, return of θ+σε, return of θ−σε, env steps of both)`` per pair, in order.
        """
        if len(noise_indices) != len(episode_specs):
            raise ValueError(f"{len(noise_indices)} noise indices for {len(episode_specs)} episode specs")
        theta = np.asarray(theta, dtype=np.float32)
        out = []
        for index, spec in zip(noise_indices, episode_specs, strict=True):
            eps = self.noise.get(int(index), theta.size)
            self._set(theta + np.float32(sigma) * eps)
            r_pos, n_pos = self.play(EpisodeSpec(*spec))
            self._set(theta - np.float32(sigma) * eps)
            r_neg, n_neg = self.play(EpisodeSpec(*spec))
            out.append((int(index), r_pos, r_neg, n_pos + n_neg))
        return out

    def validate(self, theta: np.ndarray, episode_specs: list[EpisodeSpec]) -> tuple[float, int]:
        """Mean return and total survived steps of the unperturbed θ over ``episode_specs``."""
        self._set(theta)
        results = [self.play(EpisodeSpec(*s)) for s in episode_specs]
        return float(np.mean([r for r, _ in results])), int(sum(n for _, n in results))

    def speed(self) -> dict[str, float]:
        """Env steps played and seconds spent inside rollouts since the worker was built (or last reset)."""
        return {"env_steps": self.env_steps, "rollout_s": self.rollout_s}

    def reset_speed(self) -> None:
        self.env_steps, self.rollout_s = 0, 0.0


def chunks(n: int, parts: int) -> list[slice]:
    """``parts`` contiguous, nearly equal slices of ``range(n)`` (empty ones dropped)."""
    bounds = np.linspace(0, n, max(1, parts) + 1).round().astype(int)
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


class LocalPool:
    """One in-process worker (``--workers 0``): no Ray, easiest to debug."""

    def __init__(self, **worker_kwargs: Any) -> None:
        self.worker = RolloutWorker(**worker_kwargs)
        self.n = 1

    def evaluate(self, theta, noise_indices, sigma, specs) -> list[tuple[int, float, float, int]]:
        return self.worker.evaluate(theta, list(noise_indices), sigma, list(specs))

    def validate(self, theta, specs) -> tuple[float, int]:
        return self.worker.validate(theta, list(specs))

    def speed(self) -> list[dict[str, float]]:
        return [self.worker.speed()]

    def reset_speed(self) -> None:
        self.worker.reset_speed()

    def close(self) -> None:
        pass


class RayPool:
    """``n`` Ray actors; θ is ``ray.put`` once per call, the chunks fan out, and one ``ray.get`` collects them."""

    def __init__(self, n: int, shutdown: bool = False, **worker_kwargs: Any) -> None:
        """``n`` actors built with ``worker_kwargs``; ``shutdown``: ``close`` also stops Ray (we started it)."""
        import ray

        self.ray, self.shutdown = ray, shutdown
        actor = ray.remote(num_cpus=1)(RolloutWorker)
        self.actors = [actor.remote(**worker_kwargs) for _ in range(n)]
        self.n = n

    def evaluate(self, theta, noise_indices, sigma, specs) -> list[tuple[int, float, float, int]]:
        ref = self.ray.put(np.asarray(theta, dtype=np.float32))
        parts = chunks(len(specs), self.n)
        refs = [
            a.evaluate.remote(ref, list(noise_indices[s]), sigma, list(specs[s]))
            for a, s in zip(self.actors, parts, strict=False)
        ]
        return [r for part in self.ray.get(refs) for r in part]

    def validate(self, theta, specs) -> tuple[float, int]:
        ref = self.ray.put(np.asarray(theta, dtype=np.float32))
        parts = chunks(len(specs), self.n)
        refs = [a.validate.remote(ref, list(specs[s])) for a, s in zip(self.actors, parts, strict=False)]
        results = self.ray.get(refs)
        counts = [s.stop - s.start for s in parts]
        mean = float(np.dot([m for m, _ in results], counts) / sum(counts))
        return mean, int(sum(n for _, n in results))

    def speed(self) -> list[dict[str, float]]:
        return self.ray.get([a.speed.remote() for a in self.actors])

    def reset_speed(self) -> None:
        self.ray.get([a.reset_speed.remote() for a in self.actors])

    def close(self) -> None:
        for a in self.actors:
            self.ray.kill(a)
        if self.shutdown:
            self.ray.shutdown()
