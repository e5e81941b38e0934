"""The ES learner's flags (``python -m training.train --help``): one dataclass, each field's docstring its help.

``RUN_FLAGS`` are those a resume must repeat: ``training/train.py`` refuses a checkpoint whose flags differ.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
from dataclasses import dataclass
from pathlib import Path

from training.scenarios import VALIDATION_SEED_START, check_training_seed, dataset_name

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    env: str = "l2rpn_case14_sandbox"
    """dataset to train on, by name or folder: a bundled test env (offline), or a full dataset already
    downloaded (e.g. l2rpn_neurips_2020_track1_small); made with LightSimBackend"""
    model_dir: str | None = None
    """model folder (config.json, actions.json) to roll out and to export into; default: the folder of
    submission/models whose grid signature is the env's"""
    iterations: int = 100
    """ES iterations (generations) in total, counting those of a resumed run"""
    pairs: int = 16
    """mirrored pairs per iteration: 2 x pairs episodes"""
    sigma: float = 0.02
    """standard deviation of the parameter noise"""
    lr: float = 0.01
    """Adam step size"""
    l2: float = 0.005
    """L2 weight decay coefficient of the Adam update"""
    train_k: int | None = None
    """override the model config's K (policy candidates per search) in the rollouts; the export ships this same K
    and MANIFEST.json records the override. Default: the config's K, as it ships"""
    workers: int = 0
    """rollout workers: 0 runs in-process without Ray; N starts N Ray actors"""
    ray_address: str | None = None
    """join this existing Ray cluster (e.g. 'auto' or 'host:6379') instead of starting a local one"""
    episodes: str = "critical"
    """'critical': each episode hands over to the agent --lead steps before a critical moment that a do-nothing
    scan found (an overload, a line lost, a game over; training/episodes.py) and lasts --episode-steps agent
    steps; 'random': the agent plays --episode-steps steps from a random start"""
    episode_steps: int = 96
    """agent steps of a training or validation episode at most (288 = one day at 5 minutes)"""
    lead: int = 6
    """critical episodes: do-nothing hands over this many steps before the critical moment"""
    scan: int = 288
    """critical episodes: do-nothing steps a scan looks ahead for a critical moment from the drawn start"""
    maintenance: str = "dataset"
    """'dataset': training episodes keep each time series' own maintenance plan; 'drawn': every training episode
    draws its plan from its env seed with the dataset's maintenance meta (training/maintenance.py). Validation
    always keeps the dataset's"""
    maintenance_meta: str | None = None
    """--maintenance drawn: a maintenance_meta.json (chronix2grid's format) to draw from; default: the dataset's own"""
    out: str | None = None
    """run folder for checkpoints, the CSV log and the plot; default runs/es_<env>"""
    resume: bool = False
    """continue from the checkpoint in --out (bit-identical to an uninterrupted run with the same flags)"""
    init: str | None = None
    """initial weights: a weights.npz (e.g. from training/pretrain.py) or a folder holding one"""
    validate_every: int = 5
    """validate the unperturbed θ every V iterations (and at iteration 0 and the last one)"""
    validation_episodes: int = 16
    """validation episodes, on seeds >= 50000, fixed for the whole run"""
    hidden: tuple[int, int, int] = (64, 64, 64)
    """widths of the three hidden layers of a fresh network (ignored with --init)"""
    seed: int = 10000
    """seed of the learner (noise indices, episode specs, network init); training seeds are drawn from [seed, 50000)"""
    noise_size: int = 25_000_000
    """float32 entries of the shared noise table (must exceed the number of parameters)"""
    norm_steps: int = 300
    """do-nothing steps on training seeds used for the feature normalisation of a fresh network"""
    export: bool = False
    """only export the best validated θ of the checkpoint in --out into --model-dir, without training (pass the
    run's flags: they are checked as for --resume)"""
    json: bool = False
    """print the final summary as JSON"""

    def __post_init__(self) -> None:
        check_training_seed(self.seed)
        if self.seed >= VALIDATION_SEED_START:
            raise ValueError(f"--seed must be below {VALIDATION_SEED_START} (validation seeds start there)")
        if self.train_k is not None and self.train_k < 0:
            raise ValueError(f"--train-k must be >= 0, got {self.train_k}")
        if self.episodes not in ("critical", "random"):
            raise ValueError(f"--episodes must be 'critical' or 'random', got {self.episodes!r}")
        if self.maintenance not in ("dataset", "drawn"):
            raise ValueError(f"--maintenance must be 'dataset' or 'drawn', got {self.maintenance!r}")
        if self.maintenance_meta is not None and self.maintenance != "drawn":
            raise ValueError("--maintenance-meta is only read with --maintenance drawn")
        if self.lead < 0:
            raise ValueError(f"--lead must be >= 0, got {self.lead}")
        for name in ("pairs", "episode_steps", "validate_every", "validation_episodes", "noise_size", "scan"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        if self.sigma <= 0 or self.lr <= 0 or self.l2 < 0 or self.workers < 0 or self.iterations < 0:
            raise ValueError("need --sigma > 0, --lr > 0, --l2 >= 0, --workers >= 0, --iterations >= 0")
        self.hidden = tuple(int(h) for h in self.hidden)
        self.model_dir = None if self.model_dir is None else str(Path(self.model_dir))
        self.out = str(Path(self.out or ROOT / "runs" / f"es_{dataset_name(self.env)}"))

    @property
    def overrides(self) -> dict:
        """Config keys the rollouts (and so the export) take from flags instead of the model's config.json."""
        return {} if self.train_k is None else {"k": self.train_k}


#: flags that shape a run's trajectory or its export: a resume (or --export) must repeat them exactly
RUN_FLAGS = (
    "env", "seed", "noise_size", "sigma", "pairs", "episodes", "episode_steps", "lead", "scan", "lr", "l2", "train_k",
    "validate_every", "validation_episodes", "hidden", "init", "norm_steps", "maintenance", "maintenance_meta",
)  # fmt: skip


def field_docs() -> dict[str, str]:
    """The docstring under each ``Args`` field, for ``--help``."""
    body = ast.parse(inspect.getsource(Args)).body[0].body
    return {
        a.target.id: b.value.value
        for a, b in zip(body, body[1:], strict=False)
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
    }


def parse_args(argv: list[str] | None = None, description: str | None = None) -> Args:
    """``Args`` from the command line; ``--help`` shows ``description`` and each field's docstring."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    docs = field_docs()
    for f in dataclasses.fields(Args):
        flag, default = "--" + f.name.replace("_", "-"), f.default
        if isinstance(default, bool):
            parser.add_argument(flag, action="store_true", help=docs[f.name])
        elif isinstance(default, tuple):
            parser.add_argument(flag, type=int, nargs=len(default), default=default, help=f"{docs[f.name]} {default}")
        else:
            kind = {"int | None": int, "str | None": str}.get(str(f.type), type(default))
            parser.add_argument(flag, type=kind, default=default, help=f"{docs[f.name]} (default: {default})")
    return Args(**vars(parser.parse_args(argv)))
