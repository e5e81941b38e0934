"""The pools of ES rollout workers (``training/workers.py``): one in-process, or restartable Ray actors.

``LocalPool`` runs one worker in-process (``--workers 0``). ``RayPool`` runs ``n`` restartable Ray actors: the noise
table is ``ray.put`` once and every actor maps the same object; each generation θ is put once and the tasks (one half
of a mirrored pair, or one validation episode, each; the longest first) go to whichever actor is idle (``ray.wait``),
so a slow actor does not hold up the generation. Ray restarts an actor that dies and retries its task there; a
task whose actor is gone for good is re-submitted to another actor, and a fresh actor takes the dead one's place.
Both pools return results in task order, so the learner is deterministic whatever the number of workers or
failures.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from training.episodes import EpisodeSpec
from training.es import SharedNoiseTable
from training.workers import RolloutWorker

#: Ray actor fault tolerance: restarts per actor, and retries of a task on its (restarted) actor
MAX_RESTARTS, MAX_TASK_RETRIES = 3, 3
#: times one task may be re-submitted to another actor after Ray gave up on it
MAX_RESUBMITS = 3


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

    def playable(self, specs) -> list[bool]:
        return [self.worker.playable(s) for s in specs]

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

    def playable(self, specs) -> list[bool]:
        return self.run("playable", [(tuple(s),) for s in specs], [EpisodeSpec(*s).warmup for s in specs])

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
