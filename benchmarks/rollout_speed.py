"""Rollout speed of the ES workers (training/workers.py, training/pools.py): env steps per second, and the speed-up
of more workers.

Plays a few ES generations (mirrored pairs of the shipped agent, its config.json as it ships, with a fresh policy
network, training seeds) with each worker count, on the same episode specs, and reports medians over generations.
One pool of as many actors as the largest count serves every count (a count of n dispatches to its first n
actors), and the counts take turns generation by generation, so that a change in the machine's load weighs on
all of them alike:

- ``in_rollout_steps_per_s_per_worker``: env steps per second *inside* one worker's episodes (agent + env);
- ``throughput_steps_per_s``: all env steps of a generation over its wall time, as the learner sees it;
- ``speedup``: throughput relative to the first worker count, measured in the same run;
- ``busy_share``: the share of a generation's wall time the actors spent inside episodes (the rest is dispatch,
  setting θ, and waiting for the generation's last task);
- with ``--plain``: the in-rollout speed of the same worker class in 1 and 2 plain processes (no Ray) playing the
  first generation's episodes at once, i.e. what the machine itself loses when two rollouts share it.

    python benchmarks/rollout_speed.py --env l2rpn_case14_sandbox --workers 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from submission.loader import read_config  # noqa: E402
from training.episodes import draw_specs  # noqa: E402
from training.es import SharedNoiseTable  # noqa: E402
from training.pools import RayPool  # noqa: E402
from training.scenarios import TRAIN_SEED_START, VALIDATION_SEED_START, make_env  # noqa: E402
from training.train import model_folder, observation_features  # noqa: E402
from training.workers import RolloutWorker, scenario_counts  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="l2rpn_case14_sandbox", help="dataset, by name or folder (default: %(default)s)")
    p.add_argument("--model-dir", default=None, help="model folder; default: the one of the dataset's grid")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to compare (default: 1 2)")
    p.add_argument("--generations", type=int, default=5, help="generations per worker count (default: 5)")
    p.add_argument("--pairs", type=int, default=4, help="mirrored pairs per generation (default: 4)")
    p.add_argument("--episode-steps", type=int, default=100, help="max steps per episode (default: 100)")
    p.add_argument("--train-k", type=int, default=None, help="override the config's K (default: as shipped)")
    p.add_argument("--hidden", type=int, nargs=3, default=[64, 64, 64], help="hidden widths (default: 64 64 64)")
    p.add_argument("--plain", action="store_true", help="also time the workers in plain processes, without Ray")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    return p.parse_args(argv)


def template(env, model_dir: Path, hidden: list[int]) -> dict[str, np.ndarray]:
    """A fresh seeded policy network (as training starts), normalised on 100 do-nothing steps."""
    import torch

    from training.model import PolicyNet, normalisation_stats

    config = read_config(model_dir)
    n_actions = json.loads((model_dir / config["table"]).read_text())["n_actions"]
    feats = observation_features(env, config["features"], 100, TRAIN_SEED_START)
    torch.manual_seed(TRAIN_SEED_START)
    return PolicyNet(feats.shape[1], n_actions, hidden, *normalisation_stats(feats)).to_params()


def generation(pool: RayPool, n: int, theta: np.ndarray, indices: np.ndarray, specs: list) -> tuple:
    """One generation on the pool's first ``n`` actors: (learner's throughput, each actor's in-rollout speed, the
    share of the generation's wall time the actors spent inside episodes, ``n`` actors together)."""
    actors, pool.actors = pool.actors, pool.actors[:n]
    try:
        pool.reset_speed()
        start = time.perf_counter()
        results = pool.evaluate(theta, indices, 0.02, specs)
        wall = time.perf_counter() - start
        speed = pool.speed()
    finally:
        pool.actors = pool.actors + actors[n:]  # the first n as they are now (an actor may have been replaced)
    speeds = [s["env_steps"] / s["rollout_s"] for s in speed if s["rollout_s"] > 0]
    busy = sum(s["rollout_s"] for s in speed) / (n * wall)
    return sum(r[3] for r in results) / wall, speeds, busy


def measure(pool: RayPool, counts: list[int], theta: np.ndarray, generations: list) -> dict[int, dict[str, float]]:
    """Per worker count, medians over generations of the in-rollout speed per worker and of the throughput."""
    from tqdm import tqdm

    per_worker: dict[int, list] = {n: [] for n in counts}
    throughput: dict[int, list] = {n: [] for n in counts}
    busy: dict[int, list] = {n: [] for n in counts}
    for indices, specs in tqdm(generations, desc="generations"):
        for n in counts:
            steps_per_s, speeds, share = generation(pool, n, theta, indices, specs)
            throughput[n].append(steps_per_s)
            per_worker[n] += speeds
            busy[n].append(share)
    return {
        n: {
            "in_rollout_steps_per_s_per_worker": statistics.median(per_worker[n]),
            "throughput_steps_per_s": statistics.median(throughput[n]),
            "busy_share": statistics.median(busy[n]),
        }
        for n in counts
    }


def plain_process(queue: Any, kwargs: dict, noise_size: int, theta: np.ndarray, indices: np.ndarray, specs: list):
    """A worker in a process of its own (no Ray): in-rollout steps per second over one generation's pairs."""
    worker = RolloutWorker(**kwargs, noise=SharedNoiseTable(noise_size, TRAIN_SEED_START))
    worker.evaluate_pair(theta, int(indices[0]), 0.02, specs[0])  # warm-up: the first episode loads the series
    worker.reset_speed()
    for index, spec in zip(indices, specs, strict=True):
        worker.evaluate_pair(theta, int(index), 0.02, spec)
    queue.put(worker.env_steps / worker.rollout_s)


def plain(counts: list[int], kwargs: dict, noise_size: int, theta: np.ndarray, generation: tuple) -> dict[int, float]:
    """Per count n, the median in-rollout speed of n plain processes running the same generation at once."""
    import multiprocessing

    ctx, speeds = multiprocessing.get_context("spawn"), {}
    for n in counts:
        queue = ctx.Queue()
        job = (queue, kwargs, noise_size, theta, *generation)
        procs = [ctx.Process(target=plain_process, args=job) for _ in range(n)]
        for proc in procs:
            proc.start()
        speeds[n] = statistics.median(queue.get() for _ in procs)
        for proc in procs:
            proc.join()
    return speeds


def main(argv: list[str] | None = None) -> None:
    import ray

    args = parse_args(argv)
    load_before = os.getloadavg()[0]  # other processes on the machine distort the multi-worker figures
    env = make_env(args.env)
    model_dir = Path(args.model_dir) if args.model_dir else model_folder(env)
    tpl = template(env, model_dir, args.hidden)
    theta = np.concatenate([tpl[f"{p}{i}"].ravel() for i in range(4) for p in "Wb"]).astype(np.float32)
    noise = SharedNoiseTable(max(10 * theta.size, 100_000), TRAIN_SEED_START)
    rng = np.random.default_rng(TRAIN_SEED_START)
    counts = scenario_counts(env)
    generations = [
        (
            np.array([noise.sample_index(rng, theta.size) for _ in range(args.pairs)]),
            draw_specs(rng, counts, args.pairs, args.episode_steps, TRAIN_SEED_START, VALIDATION_SEED_START),
        )
        for _ in range(args.generations)
    ]
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    ray.init(num_cpus=max(args.workers), include_dashboard=False, log_to_driver=False)
    overrides = {} if args.train_k is None else {"k": args.train_k}
    kwargs = dict(env_name=args.env, model_dir=str(model_dir), template=tpl, overrides=overrides)
    pool = RayPool(max(args.workers), noise, **kwargs)
    k = pool.info()[0]["config"].get("k")  # also waits until every actor has built its env
    generation(pool, max(args.workers), theta, *generations[0])  # warm-up: first episodes load the series
    rows = measure(pool, args.workers, theta, generations)
    pool.close()
    args.k = "N (whole table)" if k is None else k
    ray.shutdown()
    base = rows[args.workers[0]]["throughput_steps_per_s"]
    for row in rows.values():
        row["speedup"] = row["throughput_steps_per_s"] / base
    if args.plain:
        for n, speed in plain(args.workers, kwargs, noise.size, theta, generations[0]).items():
            rows[n]["plain_process_steps_per_s"] = speed
    report(args, rows, load_before)


def report(args: argparse.Namespace, rows: dict[int, dict[str, float]], load: float) -> None:
    if args.json:
        summary = {"env": args.env, "k": args.k, "cpus": os.cpu_count(), "load_before": load, "results": rows}
        print(json.dumps(summary, indent=2))
        return
    print(
        f"\n{args.env}: {args.generations} generations x {args.pairs} pairs x <= {args.episode_steps} steps, "
        f"K={args.k}, {os.cpu_count()} CPUs (1-min load before: {load:.2f}); medians over generations"
    )
    head = f"{'workers':>7}  {'steps/s per worker (in rollouts)':>32}  {'throughput steps/s':>18}  {'speed-up':>8}"
    print(f"{head}  {'busy':>5}")
    for n, r in rows.items():
        print(
            f"{n:>7}  {r['in_rollout_steps_per_s_per_worker']:>32.1f}  {r['throughput_steps_per_s']:>18.1f}"
            f"  {r['speedup']:>7.2f}x  {r['busy_share']:>5.0%}"
        )
    print("busy: the share of a generation's wall time the actors spent inside episodes (the rest: dispatch, idle)")
    if args.plain:
        print("plain processes (no Ray), steps/s per process in rollouts, all at once:")
        print("  " + ", ".join(f"{n}: {r['plain_process_steps_per_s']:.1f}" for n, r in rows.items()))


if __name__ == "__main__":
    main()
