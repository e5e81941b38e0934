"""Rollout workers for ES (paper section 4.3, Algorithm 1's inner loop): the shipped agent plays whole episodes.

A ``RolloutWorker`` holds one environment and the very ``SASAgent`` that ships: ``submission.loader.load_agent`` on
the model folder, with the env's parameters, and the folder's ``config.json`` as it is (K, redispatch, screen, …)
unless the learner passes explicit ``overrides`` (recorded in the checkpoint and exported: what ships is what was
trained). Only the agent's ``policy`` is swapped, for an ``MLPPolicy`` at θ ± σε. Each task is a pure function of
its inputs: ``evaluate_pair(θ, i, σ, spec)`` plays the *same* episode at θ + σε_i and θ − σε_i (mirrored sampling,
common random numbers), ``evaluate_theta(θ, spec)`` plays it at θ. So a retried or re-submitted task gives the same
numbers, whichever worker runs it. (One caveat: the agent's wall-clock budget ``max_ms_per_step``; when it binds,
the search depends on the machine's speed.)

Fitness, stated once (ES maximises it): the episode return

    R = Σ_t (1 − (losses_t + redispatch_t) / load_t),   losses_t = Σ obs.gen_p − Σ obs.load_p,
                                                       redispatch_t = Σ |obs.actual_dispatch|,

summed over the steps the agent survived after taking over (nothing is counted for the step that ends in a game
over, nor after, nor for the do-nothing prefix of a critical-moment episode, see ``training/episodes.py``). It is
survival time, discounted by the two cost terms of the L2RPN score (Joule losses and redispatch, in MW at the same
marginal price).

``LocalPool`` runs one worker in-process (``--workers 0``). ``RayPool`` runs ``n`` restartable Ray actors: the noise
table is ``ray.put`` once and every actor maps the same object; each generation θ is put once and the tasks (one half
of a mirrored pair, or one validation episode, each; the longest first) go to whichever actor is idle (``ray.wait``),
so a slow actor does not hold up the generation. Ray restarts an actor that dies and retries its task there; a
task whose actor is gone for good is re-submitted to another actor, and a fresh actor takes the dead one's place.
Both pools return results in task order, so the learner is deterministic whatever the number of workers or
failures.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from submission.config import validate_config
from submission.loader import load_agent, read_config
from submission.policy import MLPPolicy
from training.episodes import EpisodeSpec, first_critical_step, reset
from training.es import SharedNoiseTable
from training.maintenance import make_drawn_env
from training.model import flat_to_params
from training.scenarios import make_env, mixes

#: config keys that describe the policy network, which ES itself sets (θ): the rollouts ignore them, the export
#: writes them, and a resume does not compare them.
POLICY_KEYS = ("policy", "weights", "hidden")
#: Ray actor fault tolerance: restarts per actor, and retries of a task on its (restarted) actor
MAX_RESTARTS, MAX_TASK_RETRIES = 3, 3
#: times one task may be re-submitted to another actor after Ray gave up on it
MAX_RESUBMITS = 3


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
        self.agent = load_agent(first.action_space, model_dir, overrides=overrides, parameters=first.parameters)
        self.template = {k: np.asarray(v) for k, v in template.items()}
        self.policy = MLPPolicy(self.template, self.config["features"])
        if self.policy.n_actions != len(self.agent.table):
            raise ValueError(f"template scores {self.policy.n_actions} actions; the table has {len(self.agent.table)}")
        self.agent.policy = self.policy
        is_table = isinstance(noise, SharedNoiseTable)
        self.noise = noise if is_table else SharedNoiseTable.wrap(np.asarray(noise), noise_seed)
        self.env_steps = 0
        self.rollout_s = 0.0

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
        return total, steps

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
        """Env steps played and seconds spent inside rollouts since the worker was built (or last reset)."""
        return {"env_steps": self.env_steps, "rollout_s": self.rollout_s}

    def reset_speed(self) -> None:
        self.env_steps, self.rollout_s = 0, 0.0


def validation_mean(results: list[tuple[float, int]]) -> tuple[float, int]:
    """Mean return and total survived steps of per-episode ``(return, steps)``, in episode order."""
    return float(np.mean([r for r, _ in results])), int(sum(n for _, n in results))


class LocalPool:
    """One in-process worker (``--workers 0``): no Ray, easiest to debug."""

    def __init__(self, **worker_kwargs: Any) -> None:
        self.worker = RolloutWorker(**worker_kwargs)
        self.n = 1

    def evaluate(self, theta, noise_indices, sigma, specs) -> list[tuple[int, float, float, int]]:
        return [self.worker.evaluate_pair(theta, i, sigma, s) for i, s in zip(noise_indices, specs, strict=True)]

    def validate(self, theta, specs) -> tuple[float, int]:
        return validation_mean([self.worker.evaluate_theta(theta, s) for s in specs])

    def moments(self, specs, scan) -> list[int | None]:
        return [self.worker.critical_moment(s, scan) for s in specs]

    def info(self) -> list[dict[str, Any]]:
        return [self.worker.info()]

    def speed(self) -> list[dict[str, float]]:
        return [self.worker.speed()]

    def reset_speed(self) -> None:
        self.worker.reset_speed()

    def close(self) -> None:
        pass


class RayPool:
    """``n`` restartable Ray actors fed task by task; see the module docstring."""

    def __init__(
        self,
        n: int,
        noise: SharedNoiseTable,
        shutdown: bool = False,
        worker: type = RolloutWorker,
        **worker_kwargs: Any,
    ) -> None:
        """
        Args:
            n: number of actors (one CPU each).
            noise: the learner's noise table; put in the object store once, here.
            shutdown: ``close`` also stops Ray (the caller started it for this pool).
            worker: the actor class (``RolloutWorker``; tests pass stand-ins with the same methods).
            worker_kwargs: the other arguments of ``worker``.
        """
        import ray

        self.ray, self.shutdown, self.n = ray, shutdown, n
        # an ObjectRef argument reaches the actor as the stored array; held here so that a restart finds it
        self.noise_ref = ray.put(noise.noise)
        self.kwargs = {**worker_kwargs, "noise": self.noise_ref, "noise_seed": noise.seed}
        options = dict(num_cpus=1, max_restarts=MAX_RESTARTS, max_task_retries=MAX_TASK_RETRIES)
        self.actor_class = ray.remote(**options)(worker)
        self.actors = [self.actor_class.remote(**self.kwargs) for _ in range(n)]
        self.replaced = 0  # actors that died for good and were replaced

    def evaluate(self, theta, noise_indices, sigma, specs) -> list[tuple[int, float, float, int]]:
        """Each mirrored pair as two tasks (θ + σε, θ − σε), so that the generation's last tasks are half as long
        and the actors finish closer together; results as ``RolloutWorker.evaluate_pair`` gives them."""
        ref = self.ray.put(np.asarray(theta, dtype=np.float32))
        pairs = list(zip((int(i) for i in noise_indices), (tuple(s) for s in specs), strict=True))
        tasks = [(ref, i, sign, sigma, s) for i, s in pairs for sign in (1, -1)]
        halves = self.run("evaluate_side", tasks, [EpisodeSpec(*s).max_steps for _, s in pairs for _ in (1, -1)])
        together = zip(pairs, halves[::2], halves[1::2], strict=True)
        return [(i, pos[0], neg[0], pos[1] + neg[1]) for (i, _), pos, neg in together]

    def validate(self, theta, specs) -> tuple[float, int]:
        ref = self.ray.put(np.asarray(theta, dtype=np.float32))
        costs = [EpisodeSpec(*s).max_steps for s in specs]
        return validation_mean(self.run("evaluate_theta", [(ref, tuple(s)) for s in specs], costs))

    def moments(self, specs, scan) -> list[int | None]:
        costs = [EpisodeSpec(*s).start + int(scan) for s in specs]
        return self.run("critical_moment", [(tuple(s), int(scan)) for s in specs], costs)

    def _submit(self, actor: Any, method: str, args: tuple) -> Any:
        return getattr(actor, method).remote(*args)

    def run(self, method: str, tasks: list[tuple], costs: list[float] | None = None) -> list[Any]:
        """``method(*args)`` for each task on the next idle actor; results in task order. ``costs``: each task's
        expected cost (an episode's steps from the start of its series, do-nothing prefix included): the costliest
        go first, so that the generation does not end waiting on one long task started last."""
        from ray.exceptions import ActorDiedError, RayActorError

        results: list[Any] = [None] * len(tasks)
        queue = sorted(range(len(tasks)), key=lambda t: -costs[t]) if costs is not None else list(range(len(tasks)))
        attempts, idle = [0] * len(tasks), list(self.actors)
        in_flight: dict[Any, tuple[int, Any]] = {}
        while queue or in_flight:
            while queue and idle:
                actor, task = idle.pop(0), queue.pop(0)
                in_flight[self._submit(actor, method, tasks[task])] = (task, actor)
            (ref,), _ = self.ray.wait(list(in_flight), num_returns=1)
            task, actor = in_flight.pop(ref)
            try:
                results[task] = self.ray.get(ref)  # ready: does not block
                idle.append(actor)
            except RayActorError as exc:
                if exc.actor_init_failed or attempts[task] >= MAX_RESUBMITS:
                    raise RuntimeError(f"rollout task {task} of {method} failed {attempts[task] + 1} times") from exc
                attempts[task] += 1
                queue.insert(0, task)  # to the next idle actor
                print(
                    f"warning: a rollout actor was lost ({type(exc).__name__}); task {task} re-submitted",
                    file=sys.stderr,
                )
                if isinstance(exc, ActorDiedError):  # gone for good: a fresh actor takes its place
                    idle.append(self._replace(actor))
                else:  # unavailable for now: it comes back once Ray has restarted it
                    idle.append(actor)
        return results

    def _replace(self, actor: Any) -> Any:
        self.ray.kill(actor, no_restart=True)
        fresh = self.actor_class.remote(**self.kwargs)
        self.actors[self.actors.index(actor)] = fresh
        self.replaced += 1
        return fresh

    def info(self) -> list[dict[str, Any]]:
        return self.ray.get([a.info.remote() for a in self.actors])

    def speed(self) -> list[dict[str, float]]:
        return self.ray.get([a.speed.remote() for a in self.actors])

    def reset_speed(self) -> None:
        self.ray.get([a.reset_speed.remote() for a in self.actors])

    def close(self) -> None:
        for a in self.actors:
            self.ray.kill(a)
        if self.shutdown:
            self.ray.shutdown()
