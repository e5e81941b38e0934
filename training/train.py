"""The ES learner (paper section 4.3, Algorithm 1): train the SAS policy network by evolution strategies.

Each iteration draws ``pairs`` noise indices and episode specs, has the workers (``training/workers.py``) play the
shipped agent at θ ± σε on them, turns the returns into the centered-rank gradient estimate and takes one Adam
step (ES maximises return; see ``training/es.py``). Every ``validate_every`` iterations the unperturbed θ plays
fixed validation episodes (seeds >= 50000) and the best validated θ is kept. Each iteration writes a CSV row and
one atomic checkpoint (``checkpoint.npz``, no pickle, stamped with its iteration); ``--resume`` continues
bit-identically and refuses flags or a model config that differ from the checkpoint's. The rollouts play the model
folder's config.json as it ships; ``--train-k`` is the one explicit override. The end exports ``weights.npz``, the
config the rollouts played (with the learned policy) as ``config.json``, and the ``training`` stage of
``MANIFEST.json`` (which records that config) into ``--model-dir``.

    python -m training.train --env l2rpn_case14_sandbox --iterations 50 --pairs 16 --workers 2
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python training/train.py` as well as `python -m training.train`
    sys.path.insert(0, str(ROOT))

from submission.config import validate_config  # noqa: E402
from submission.features import extract  # noqa: E402
from submission.policy import load_params  # noqa: E402
from training import train_args  # noqa: E402
from training.artifacts import CHECKPOINT, append_log, export, load_checkpoint, plot_curve, save_checkpoint  # noqa: E402
from training.episodes import random_episodes, random_validation_episodes, training_episodes, validation_episodes  # noqa: E402
from training.es import Adam, SharedNoiseTable, es_gradient  # noqa: E402
from training.maintenance import load_meta  # noqa: E402
from training.model import normalisation_stats, params_to_flat  # noqa: E402
from training.pools import LocalPool, RayPool  # noqa: E402
from training.scenarios import make_env, mixes  # noqa: E402
from training.train_args import RUN_FLAGS, Args  # noqa: E402
from training.workers import POLICY_KEYS, EpisodeSpec, rollout_config, scenario_counts  # noqa: E402


def parse_args(argv: list[str] | None = None) -> Args:
    return train_args.parse_args(argv, __doc__)


# -- episodes --------------------------------------------------------------------------------------------------------
def observation_features(env: Any, attributes: list[str], n_steps: int, seed: int) -> np.ndarray:
    """Features of ``n_steps`` observations of do-nothing episodes on training seeds ``seed, seed + 1, …``."""
    rows: list[np.ndarray] = []
    envs = list(mixes(env).values())
    for episode in range(n_steps):
        e = envs[episode % len(envs)]
        obs, done = e.reset(seed=seed + episode, options={"time serie id": episode}), False
        while not done and len(rows) < n_steps:
            rows.append(extract(obs, attributes))
            obs, _, done, _ = e.step(e.action_space({}))
        if len(rows) >= n_steps:
            break
    return np.stack(rows)


# -- state: initial, checkpoint, export --------------------------------------------------------------------------------
def initial_params(args: Args, env: Any, config: dict, n_actions: int) -> dict[str, np.ndarray]:
    """Submission-layout arrays of the starting policy: from --init, else a fresh seeded PolicyNet."""
    if args.init:
        path = Path(args.init)
        return load_params(path / "weights.npz" if path.is_dir() else path)
    import torch

    from training.model import PolicyNet

    feats = observation_features(env, config["features"], args.norm_steps, args.seed)
    mean, std = normalisation_stats(feats)
    torch.manual_seed(args.seed)
    return PolicyNet(feats.shape[1], n_actions, args.hidden, mean, std).to_params()


class Learner:
    """θ, the optimiser, the learner's generator, the best validated θ and the rollout config: a checkpoint."""

    def __init__(self, args: Args, template: dict[str, np.ndarray], config: dict) -> None:
        """``config``: what the rollouts play (``training.workers.rollout_config``), exported at the end."""
        self.args, self.template, self.config = args, template, config
        self.theta = params_to_flat(template)
        self.adam = Adam(self.theta.size, lr=args.lr, l2coeff=args.l2)
        self.rng = np.random.default_rng(args.seed)
        self.iteration, self.episodes = 0, 0
        self.best_theta, self.best_validation, self.best_iteration = self.theta.copy(), -np.inf, -1
        self.last_validation, self.last_validation_steps = float("nan"), 0

    def arrays(self) -> dict[str, np.ndarray]:
        adam = {f"adam_{k}": v for k, v in self.adam.state_dict().items()}
        tpl = {f"template_{k}": v for k, v in self.template.items()}
        return {"theta": self.theta, "best_theta": self.best_theta, **adam, **tpl}

    def meta(self) -> dict:
        return {
            "iteration": self.iteration,
            "episodes": self.episodes,
            "rng_state": self.rng.bit_generator.state,
            "best_validation": float(self.best_validation),
            "best_iteration": self.best_iteration,
            "last_validation": float(self.last_validation),
            "args": dataclasses.asdict(self.args),
            "rollout_config": self.config,
        }

    @classmethod
    def from_checkpoint(cls, args: Args, out: Path, config: dict) -> Learner:
        """The learner of the checkpoint in ``out``; refuses ``args`` or a ``config`` other than the checkpoint's."""
        arrays, meta = load_checkpoint(out)
        check_same_run(args, config, meta, out)
        template = {k.removeprefix("template_"): v for k, v in arrays.items() if k.startswith("template_")}
        self = cls(args, template, meta["rollout_config"])
        self.theta, self.best_theta = arrays["theta"], arrays["best_theta"]
        self.adam.load_state_dict({k.removeprefix("adam_"): v for k, v in arrays.items() if k.startswith("adam_")})
        self.rng.bit_generator.state = meta["rng_state"]
        self.iteration, self.episodes = meta["iteration"], meta["episodes"]
        self.best_validation, self.best_iteration = meta["best_validation"], meta["best_iteration"]
        self.last_validation = meta["last_validation"]
        return self

    def validate(self, pool: Any, specs: list[EpisodeSpec]) -> float:
        value, self.last_validation_steps = pool.validate(self.theta, specs)
        self.last_validation = value
        if value > self.best_validation:
            self.best_theta, self.best_validation, self.best_iteration = self.theta.copy(), value, self.iteration
        return value

    def step(self, pool: Any, noise: SharedNoiseTable, counts: dict) -> dict[str, float]:
        """One ES generation: sample, roll out, estimate the gradient, ascend it with Adam."""
        args, dim = self.args, self.theta.size
        indices = np.array([noise.sample_index(self.rng, dim) for _ in range(args.pairs)], dtype=np.int64)
        start, scanned = time.perf_counter(), 0
        if args.episodes == "critical":
            specs, scanned = training_episodes(self.rng, counts, lambda b: pool.moments(b, args.scan), args.pairs, args)
        else:
            specs, scanned = random_episodes(self.rng, counts, pool.playable, args.pairs, args)
        scan_s, start = time.perf_counter() - start, time.perf_counter()
        pool.reset_speed()
        results = pool.evaluate(self.theta, indices, args.sigma, specs)
        wall = time.perf_counter() - start
        over_budget = sum(int(s["over_budget_steps"]) for s in pool.speed())
        assert [r[0] for r in results] == indices.tolist(), "workers returned pairs out of order"
        r_pos = np.array([r[1] for r in results], dtype=np.float64)
        r_neg = np.array([r[2] for r in results], dtype=np.float64)
        g = es_gradient(r_pos, r_neg, indices, noise, args.sigma, dim)
        self.theta = self.adam.update(self.theta, g)
        self.iteration += 1
        self.episodes += 2 * args.pairs
        both = np.concatenate([r_pos, r_neg])
        steps = sum(r[3] for r in results)
        return {
            "mean_fitness": float(both.mean()),
            "max_fitness": float(both.max()),
            "min_fitness": float(both.min()),
            "fitness_std": float(both.std()),  # the spread that the gradient estimate is made of
            "pairs_differing": float(np.mean(np.abs(r_pos - r_neg) > 1e-9)),  # share of pairs with r+ != r-
            "mean_warmup": float(np.mean([s.warmup for s in specs])),
            "draws_scanned": scanned,
            "scan_s": scan_s,
            "env_steps_per_s": steps / wall,
            "over_budget_steps": over_budget,  # agent steps the shipped act budget would have cut short
        }


def check_same_run(args: Args, config: dict, meta: dict, out: Path) -> None:
    """Refuse to continue (or export) a checkpoint with other run flags or another model config, naming them all."""
    now = json.loads(json.dumps(dataclasses.asdict(args)))  # tuples as lists, as the checkpoint stores them
    diffs = [
        f"--{k.replace('_', '-')} {meta['args'].get(k)!r} in the checkpoint, {now[k]!r} now"
        for k in RUN_FLAGS
        if meta["args"].get(k) != now[k]
    ]
    before, after = (validate_config(c, out) for c in (meta["rollout_config"], config))
    diffs += [
        f"config.json {k!r} {before[k]!r} in the checkpoint's rollouts, {after[k]!r} now"
        for k in sorted(set(before) | set(after))
        if k not in POLICY_KEYS and before.get(k) != after.get(k)
    ]
    if diffs:
        raise ValueError(
            f"{out / CHECKPOINT} is another run's: " + "; ".join(diffs) + ". Repeat the checkpoint's flags and "
            "model config to continue it bit-identically, or pass another --out to start a new run"
        )


# -- the run ---------------------------------------------------------------------------------------------------------
def make_pool(
    args: Args, template: dict[str, np.ndarray], noise: SharedNoiseTable, maintenance_meta: dict | None = None
) -> LocalPool | RayPool:
    """The rollout workers: in-process for ``--workers 0``, else Ray actors sharing the one ``noise`` table;
    ``maintenance_meta`` (``--maintenance drawn``) lets them play training episodes with drawn maintenance."""
    kwargs = dict(env_name=args.env, model_dir=args.model_dir, template=template, overrides=args.overrides)
    if maintenance_meta is not None:
        kwargs["maintenance_meta"] = maintenance_meta
    if args.workers == 0 and args.ray_address is None:
        return LocalPool(noise=noise, **kwargs)
    import ray

    started = not ray.is_initialized()
    if started:
        if args.ray_address:
            ray.init(address=args.ray_address, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
        else:  # local actors inherit this environment, so they import `submission` and `training`
            os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
            ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    return RayPool(max(1, args.workers), noise, shutdown=started, **kwargs)


def train_loop(args: Args, learner: Learner, pool: Any, noise: SharedNoiseTable, counts: dict, out: Path) -> None:
    """Iterate up to ``args.iterations``: one generation, maybe a validation, a CSV row and a checkpoint each."""
    from tqdm import tqdm

    log = out / "log.csv"
    if args.episodes == "critical":
        val_specs = validation_episodes(counts, lambda b: pool.moments(b, args.scan), args.validation_episodes, args)
    else:
        val_specs = random_validation_episodes(counts, pool.playable, args.validation_episodes, args.episode_steps)
    if learner.iteration == 0:
        t0 = time.perf_counter()
        value = learner.validate(pool, val_specs)
        row = {"iteration": 0, "validation_return": value, "validation_steps": learner.last_validation_steps}
        append_log(log, {**row, "wall_s": time.perf_counter() - t0}, 0)
        save_checkpoint(out, learner.arrays(), learner.meta())
    bar = tqdm(range(learner.iteration, args.iterations), desc="ES", unit="it", initial=learner.iteration)
    for _ in bar:
        t0, keep = time.perf_counter(), learner.iteration
        row = learner.step(pool, noise, counts)
        it = learner.iteration
        if it % args.validate_every == 0 or it == args.iterations:
            row["validation_return"] = learner.validate(pool, val_specs)
            row["validation_steps"] = learner.last_validation_steps
        row.update(iteration=it, episodes=learner.episodes, wall_s=time.perf_counter() - t0)
        append_log(log, row, keep)  # a kill before the checkpoint below: the resume redoes `it` and this row
        save_checkpoint(out, learner.arrays(), learner.meta())
        bar.set_postfix(fit=f"{row['mean_fitness']:.1f}", val=f"{learner.last_validation:.1f}")


def model_folder(env: Any) -> Path:
    """The shipped model folder of ``env``'s grid (by grid signature), whatever the dataset is called."""
    from submission.loader import find_model

    return find_model(next(iter(mixes(env).values())).action_space, ROOT / "submission")


def run(args: Args) -> dict:
    """Train (or, with ``args.export``, only export); returns the summary."""
    env = make_env(args.env)
    if args.model_dir is None:
        args.model_dir = str(model_folder(env))
    out, model_dir = Path(args.out), Path(args.model_dir)
    out.mkdir(parents=True, exist_ok=True)
    counts = scenario_counts(env)
    config = rollout_config(model_dir, args.overrides)
    if args.resume or args.export:
        learner = Learner.from_checkpoint(args, out, config)
    elif (out / CHECKPOINT).is_file() or (out / "checkpoint.json").is_file():
        raise FileExistsError(f"{out} holds a checkpoint: pass --resume to continue it, or another --out")
    else:
        n_actions = json.loads((model_dir / config["table"]).read_text())["n_actions"]
        learner = Learner(args, initial_params(args, env, config, n_actions), config)
    start_wall = time.perf_counter()
    if not args.export and learner.iteration < args.iterations:
        noise = SharedNoiseTable(args.noise_size, args.seed)  # the only table: workers map it, never rebuild it
        meta = load_meta(env, args.maintenance_meta) if args.maintenance == "drawn" else None
        pool = make_pool(args, learner.template, noise, meta)
        try:
            train_loop(args, learner, pool, noise, counts, out)
        finally:
            pool.close()
        plot_curve(out / "log.csv", out / "training_curve.png")
    weights = export(args, learner.template, learner.best_theta, learner.meta())
    return {
        "env": args.env,
        "iterations": learner.iteration,
        "episodes": learner.episodes,
        "best_validation_return": learner.best_validation,
        "best_iteration": learner.best_iteration,
        "last_validation_return": learner.last_validation,
        "n_params": int(learner.theta.size),
        "wall_s": round(time.perf_counter() - start_wall, 1),
        "weights": str(weights),
        "out": str(out),
    }


def train(env: Any, name: str = "SAS", iterations: int = 10, save_path: str | None = None,
          load_path: str | None = None, **kwargs: Any) -> dict:  # fmt: skip
    """l2rpn-baselines entry point.

    Args:
        env: a grid2op environment (only its dataset name is used: every worker makes its own).
        name: the run's name; checkpoints go to ``runs/<name>`` unless ``out`` is given.
        iterations: ES iterations.
        save_path: model folder to export into (``--model-dir``); default ``submission/models/<env>``.
        load_path: initial weights (``--init``): a weights.npz or a folder with one.
        kwargs: any other ``Args`` field (``pairs``, ``sigma``, ``workers``, …).
    """
    kwargs.setdefault("out", str(ROOT / "runs" / name))
    args = Args(env=Path(env.get_path_env()).name, iterations=iterations, model_dir=save_path, init=load_path, **kwargs)
    return run(args)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    summary = run(args)
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    width = max(map(len, summary))
    for key, value in summary.items():
        print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else f"{key:<{width}}  {value}")


if __name__ == "__main__":
    main()
