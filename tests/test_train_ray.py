"""The ES learner on Ray (training/pools.py ``RayPool``): shared noise, dynamic dispatch, lost actors.

One local Ray instance with 2 CPUs for the module. The crash tests run the CLI with 2 actors, one of which dies
(``os._exit``) halfway through its first episode: Ray restarts it and retries the task, or (no restarts
left) the pool re-submits the task to the other actor and replaces the dead one; either way θ is bit-identical to
an undisturbed in-process run.
"""

import os
import time

import numpy as np
import pytest
from test_train import GRID, TINY, model_copy, theta

from training import pools as pool_module
from training import train as tr
from training.artifacts import load_checkpoint
from training.es import SharedNoiseTable
from training.pools import RayPool
from training.workers import EpisodeSpec, RolloutWorker

ray = pytest.importorskip("ray")
TESTS = os.path.dirname(os.path.abspath(__file__))


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """2 CPUs at most (the machine is shared); actors import `submission`, `training` and this module."""
    paths = [tr.ROOT, TESTS, os.environ.get("PYTHONPATH")]
    os.environ["PYTHONPATH"] = os.pathsep.join(str(p) for p in paths if p)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An undisturbed 1-iteration in-process run and its model folder."""
    root = tmp_path_factory.mktemp("ray")
    model_copy(root)
    run(root, "local")
    return root


def run(root, name, *extra):
    out = root / name
    tr.main([*TINY, "--model-dir", str(root / "model"), "--out", str(out), "--iterations", "1", "--json", *extra])
    return out


def test_noise_table_is_put_once_and_mapped_by_every_actor(reference, monkeypatch):
    arrays, _ = load_checkpoint(reference / "local")
    template = {k.removeprefix("template_"): v for k, v in arrays.items() if k.startswith("template_")}
    noise, puts, put = SharedNoiseTable(100000, 10000), [], ray.put
    monkeypatch.setattr(ray, "put", lambda value, **kw: puts.append(np.size(value)) or put(value, **kw))
    kwargs = dict(env_name=GRID, model_dir=reference / "model", template=template)
    pool = RayPool(2, noise, **kwargs)
    try:
        info = pool.info()
        assert isinstance(pool.kwargs["noise"], ray.ObjectRef)
        assert [i["noise_mapped"] for i in info] == [True, True]  # read-only object-store views, not rebuilt
        assert {i["noise_size"] for i in info} == {noise.size} and len({i["pid"] for i in info}) == 2
        specs = [EpisodeSpec(0, 10001, 5, 15), EpisodeSpec(1, 10002, 0, 15), EpisodeSpec(0, 10003, 9, 15)]
        indices = [3, 500, 77]
        first = pool.evaluate(arrays["theta"], indices, 0.5, specs)
        assert pool.evaluate(arrays["theta"], indices, 0.5, specs) == first
        pool.validate(arrays["theta"], specs[:2])
    finally:
        pool.close()
    assert puts == [noise.size] + [arrays["theta"].size] * 3  # the table once, θ once per call
    local = RolloutWorker(GRID, reference / "model", template, noise)  # the same numbers in-process
    assert [local.evaluate_pair(arrays["theta"], i, 0.5, s) for i, s in zip(indices, specs, strict=True)] == first


class Sleepy:
    """A stand-in worker: the first actor built takes 1 s per task, the others 0.05 s; a half pair's "steps" say
    whether the slow actor played it (1) or not (0)."""

    def __init__(self, noise, noise_seed, marker):
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
            self.delay = 1.0
        except FileExistsError:
            self.delay = 0.05
        self.noise = noise

    def info(self):
        return {"pid": os.getpid()}

    def evaluate_side(self, theta, index, sign, sigma, spec):
        time.sleep(self.delay)
        return float(theta[0] + sign * self.noise[index]), int(self.delay == 1.0)


def test_idle_actors_take_the_next_task_so_a_slow_one_does_not_hold_the_generation(tmp_path):
    noise = SharedNoiseTable(1000, 0)
    pool = RayPool(2, noise, worker=Sleepy, marker=str(tmp_path / "slow"))
    try:
        pool.info()  # both actors built
        start = time.perf_counter()
        specs = [EpisodeSpec(0, seed, 0, 1) for seed in range(8)]
        results = pool.evaluate(np.ones(4, np.float32), list(range(8)), 0.1, specs)
        wall = time.perf_counter() - start
    finally:
        pool.close()
    one = np.float32(1)
    expected = [(i, float(one + noise.noise[i]), float(one - noise.noise[i])) for i in range(8)]
    assert [r[:3] for r in results] == expected  # each pair's two halves put together, in task order
    assert sum(r[3] for r in results) <= 3  # static halves would give each actor 8 of the 16 halves, 8 s
    assert wall < 3.0


class CrashOnce(RolloutWorker):
    """The shipped rollout worker, except that the first actor to start a task dies halfway through it."""

    def __init__(self, crash_marker, **kwargs):
        super().__init__(**kwargs)
        self.marker = crash_marker

    def evaluate_side(self, theta, index, sign, sigma, spec):
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return super().evaluate_side(theta, index, sign, sigma, spec)
        self._set(theta)
        self.play(EpisodeSpec(*spec))
        os._exit(1)  # a crash mid-task: no exception, no cleanup


@pytest.mark.parametrize("restarts", [3, 0], ids=["restarted-and-retried", "dead-so-resubmitted"])
def test_an_actor_dying_mid_generation_leaves_theta_unchanged(reference, monkeypatch, tmp_path, restarts):
    pools = []

    def pool(*args, **kwargs):
        pools.append(RayPool(*args, worker=CrashOnce, crash_marker=str(tmp_path / "crashed"), **kwargs))
        return pools[-1]

    monkeypatch.setattr(pool_module, "MAX_RESTARTS", restarts)
    monkeypatch.setattr(pool_module, "MAX_TASK_RETRIES", restarts)
    monkeypatch.setattr(tr, "RayPool", pool)
    out = run(reference, f"crash_{restarts}", "--workers", "2")
    assert (tmp_path / "crashed").is_file() and pools[0].replaced == (0 if restarts else 1)
    assert np.array_equal(theta(out), theta(reference / "local"))
    assert load_checkpoint(out)[1]["iteration"] == 1


class Doomed(Sleepy):
    """A stand-in worker whose every task kills it: the pool must give up, not replace actors forever."""

    def evaluate_side(self, theta, index, sign, sigma, spec):
        os._exit(1)


def test_a_task_that_kills_every_actor_fails_after_a_few_attempts(tmp_path, monkeypatch):
    monkeypatch.setattr(pool_module, "MAX_RESTARTS", 0)
    monkeypatch.setattr(pool_module, "MAX_TASK_RETRIES", 0)
    monkeypatch.setattr(pool_module, "MAX_RESUBMITS", 1)
    pool = RayPool(1, SharedNoiseTable(100, 0), worker=Doomed, marker=str(tmp_path / "slow"))
    try:
        with pytest.raises(
            RuntimeError, match=f"rollout task 0 of evaluate_side failed {pool_module.MAX_RESUBMITS + 1} times"
        ):
            pool.evaluate(np.ones(4, np.float32), [0], 0.1, [EpisodeSpec(0, 1, 0, 1)])
        assert pool.replaced == 1
    finally:
        pool.close()
