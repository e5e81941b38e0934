"""What an ES run writes: its checkpoint, the CSV log, the training curve, and the export into a model folder.

Split from ``training/train.py`` so that the learner loop reads on its own; see that module for the algorithm.

The checkpoint is one ``checkpoint.npz`` (no pickle): θ, the Adam state and the template as arrays, and the rest
(iteration, generator state, best validation, the run's flags and rollout config) as JSON bytes in ``meta_json``,
stamped with its ``iteration``. It and ``log.csv`` are written whole to a temp file that ``os.replace`` then moves
into place, so a kill at any moment leaves the previous version or the new one, never a mix.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from training.manifest import command_line, sha256, update_manifest
from training.model import flat_to_params
from training.scenarios import VALIDATION_SEED_START
from training.workers import POLICY_KEYS

LOG_FIELDS = [
    "iteration", "mean_fitness", "max_fitness", "min_fitness", "fitness_std", "pairs_differing", "validation_return",
    "validation_steps", "mean_warmup", "draws_scanned", "scan_s", "episodes", "wall_s", "env_steps_per_s",
    "over_budget_steps",
]  # fmt: skip
CHECKPOINT = "checkpoint.npz"
_RESERVED = ("meta_json", "iteration")  # checkpoint entries that are not the learner's arrays


def _publish(tmp: Path, path: Path) -> None:
    """Move the fully written ``tmp`` over ``path`` in one step (atomic on POSIX and Windows)."""
    os.replace(tmp, path)


def save_checkpoint(out: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write the one checkpoint file of ``out`` atomically; ``meta["iteration"]`` stamps it."""
    clash = set(arrays) & set(_RESERVED)
    if clash:
        raise ValueError(f"checkpoint array names {sorted(clash)} are reserved")
    meta_json = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    tmp = out / "checkpoint.tmp.npz"
    with tmp.open("wb") as fh:
        np.savez(fh, meta_json=meta_json, iteration=np.array(meta["iteration"], dtype=np.int64), **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    _publish(tmp, out / CHECKPOINT)


def load_checkpoint(out: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The learner's arrays and the metadata of the checkpoint in ``out``."""
    path = out / CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"--resume/--export: no {CHECKPOINT} in {out}; run without --resume first")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    if "meta_json" not in arrays:
        raise ValueError(
            f"{path} is an older two-file checkpoint (with checkpoint.json), which a kill between its writes could "
            "leave inconsistent; it cannot be resumed bit-identically: start a new --out"
        )
    meta = json.loads(arrays.pop("meta_json").tobytes().decode())
    stamp = int(arrays.pop("iteration"))
    if stamp != meta["iteration"]:
        raise ValueError(f"{path}: stamped iteration {stamp} but its metadata says {meta['iteration']}")
    return arrays, meta


def init_record(init: str | Path | None) -> dict | None:
    """Where the initial θ came from: the weights file, its hash, and the pre-training report beside it."""
    if not init:
        return None
    path = Path(init)
    path = path / "weights.npz" if path.is_dir() else path
    report = path.parent / "pretrain_report.json"
    return {
        "weights": str(path),
        "sha256": sha256(path),
        "pretrain": json.loads(report.read_text()).get("command") if report.is_file() else None,
    }


def _finite(value: float) -> float | None:
    """JSON has no NaN or infinity: a figure that was never measured is null."""
    return float(value) if np.isfinite(value) else None


def export(args: Any, template: dict, best_theta: np.ndarray, meta: dict) -> Path:
    """Write the best validated θ as ``weights.npz`` and point ``config.json`` and ``MANIFEST.json`` at it."""
    model_dir = Path(args.model_dir)
    params = flat_to_params(best_theta, template)
    np.savez(model_dir / "weights.npz", **params)
    hidden = [int(params[f"W{i}"].shape[1]) for i in range(3)]
    trained = {k: v for k, v in meta["rollout_config"].items() if k not in POLICY_KEYS}
    config = {**trained, "policy": "learned", "weights": "weights.npz", "hidden": hidden}  # what the rollouts played
    (model_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    data = {
        "env": args.env,
        "train_seeds": [args.seed, VALIDATION_SEED_START],
        "validation_seeds": f"{VALIDATION_SEED_START} + j for the j-th validation draw that "
        + ("outlives its do-nothing prefix" if args.episodes == "random" else "has a critical moment"),
        "episodes": args.episodes,
        "lead": args.lead,
        "scan": args.scan,
        "maintenance": getattr(args, "maintenance", "dataset"),  # 'drawn': training episodes drew their plans
        "maintenance_meta": getattr(args, "maintenance_meta", None),  # null: the dataset's own meta
        "iterations": meta["iteration"],
        "pairs": args.pairs,
        "sigma": args.sigma,
        "lr": args.lr,
        "l2": args.l2,
        "rollout_overrides": args.overrides,
        "rollout_config": trained,
        "exported_config": "the rollout config, with the learned policy (policy, weights, hidden)",
        "act_budget": "max_ms_per_step is not applied in rollouts (each is a pure function of its task); "
        "log.csv counts the steps per iteration that outran it (over_budget_steps)",
        "episode_steps": args.episode_steps,
        "best_validation_return": _finite(meta["best_validation"]),  # null: never validated (--iterations 0)
        "best_iteration": meta["best_iteration"],
        "last_validation_return": _finite(meta["last_validation"]),
        "validation_episodes": args.validation_episodes,
        "init": init_record(args.init),
    }
    update_manifest(model_dir, "training", {"command": command_line(), "data": data}, ["weights.npz", "config.json"])
    return model_dir / "weights.npz"


def append_log(path: Path, row: dict, keep_until: int | None = None) -> None:
    """Append ``row`` to the CSV; with ``keep_until`` first drop rows past that iteration (a resumed run)."""
    rows = []
    if path.is_file():
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    if keep_until is not None:
        rows = [r for r in rows if int(r["iteration"]) <= keep_until]
    rows.append({k: row.get(k, "") for k in LOG_FIELDS})
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, LOG_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    _publish(tmp, path)


def plot_curve(log: Path, png: Path) -> None:
    """The run's curve: the generation's fitness above; below, the validation return as a change from iteration 0's
    (a gain of a few thousandths, as losses give, is invisible on the fitness scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with log.open(newline="") as fh:
        rows = list(csv.DictReader(fh))

    def series(key: str) -> tuple[list[int], list[float]]:
        pts = [(int(r["iteration"]), float(r[key])) for r in rows if r[key] not in ("", "nan")]
        return [p[0] for p in pts], [p[1] for p in pts]

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, height_ratios=(3, 2))
    for key, style in (("mean_fitness", "-"), ("max_fitness", ":"), ("min_fitness", ":")):
        top.plot(*series(key), style, label=key.replace("_", " "))
    top.set_ylabel("episode return\nΣ (1 − (losses + redispatch) / load)")
    top.legend()
    it, val = series("validation_return")
    if val:
        bottom.plot(it, [v - val[0] for v in val], "o-", color="tab:red")
        bottom.axhline(0.0, color="grey", lw=0.8)
        bottom.set_ylabel(f"validation return − {val[0]:.4f}")
    bottom.set_xlabel("iteration")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
