"""Supervised pre-training of the policy network on the action-set labels (paper section 4.3, imitation step).

``training/action_set.py`` writes ``labels.npz``: at each critical state the features, the simulated max rho
(*risk*, lower is better) of every table action and the risk of doing nothing. This module fits
``training.model.PolicyNet`` so that its softmax over the table puts mass on the actions that work best there:

- target per state: ``softmax(-risk / T)`` over the actions with finite risk that *beat do-nothing* (risk below
  ``do_nothing_risk``, or any finite risk when do-nothing ends the game); states with no such action are skipped;
- loss: cross-entropy with the soft target, full-batch Adam, seeded (two runs with one seed give identical weights);
- normalisation ``mean``/``std`` from the training split's features;
- report on a held-out split (seeded permutation of the state indices): top-k *hit rate*, the fraction of held-out
  states whose top-k contains an action that *resolves* the state (risk < 1 and beats do-nothing), for the policy,
  for the table's own order (indices 0..k-1, the ``table-order`` baseline) and for an oracle (any table action).

    python -m training.pretrain --labels runs/table_track1/labels.npz --out runs/pretrain_track1/weights.npz

writes ``weights.npz`` (``PolicyNet.export_npz``, loadable by ``submission.policy.MLPPolicy``) and
``pretrain_report.json`` next to it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from submission.policy import MLPPolicy, top_k
from training.manifest import command_line, git_commit, sha256
from training.model import PolicyNet, normalisation_stats

REPORT_NAME = "pretrain_report.json"
HIT_KS = (1, 10)
RESOLVED_RISK = 1.0  # a state is resolved when no line is overloaded after the action


# ---------------------------------------------------------------------------------------------------------------
# Labels: load and check, targets, hit rates (pure numpy)
# ---------------------------------------------------------------------------------------------------------------
def load_labels(path: str | Path) -> dict[str, np.ndarray]:
    """``features`` (n, f), ``risks`` (n, a), ``do_nothing_risk`` (n,) as float32, shapes checked."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"labels file {path} does not exist; build it with python -m training.action_set")
    with np.load(path, allow_pickle=False) as data:
        missing = [k for k in ("features", "risks", "do_nothing_risk") if k not in data.files]
        if missing:
            raise ValueError(
                f"{path} misses arrays {missing} (has {data.files}); is it a training.action_set labels.npz?"
            )
        out = {k: np.asarray(data[k], dtype=np.float32) for k in ("features", "risks", "do_nothing_risk")}
    f, r, dn = out["features"], out["risks"], out["do_nothing_risk"]
    if f.ndim != 2 or r.ndim != 2 or dn.ndim != 1 or not (f.shape[0] == r.shape[0] == dn.shape[0]):
        raise ValueError(
            f"{path}: expected features (n, f), risks (n, a), do_nothing_risk (n,) with one n; "
            f"got {f.shape}, {r.shape}, {dn.shape}"
        )
    if f.shape[0] < 2 or r.shape[1] == 0:
        raise ValueError(f"{path}: need at least 2 states and 1 action, got {r.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError(f"{path}: features contain NaN or inf")
    return out


def load_label_files(paths: Sequence[str | Path]) -> dict[str, np.ndarray]:
    """``load_labels`` of each file, concatenated state by state (the same table and features in every file)."""
    parts = [load_labels(p) for p in paths]
    if not parts:
        raise ValueError("no labels file given")
    shapes = {(p["features"].shape[1], p["risks"].shape[1]) for p in parts}
    if len(shapes) > 1:
        raise ValueError(f"labels files {[str(p) for p in paths]} disagree on (features, actions): {sorted(shapes)}")
    return {k: np.concatenate([p[k] for p in parts]) for k in ("features", "risks", "do_nothing_risk")}


def beats_do_nothing(risks: np.ndarray, do_nothing_risk: np.ndarray) -> np.ndarray:
    """(n, a) bool: finite risk below do-nothing's (any finite risk where do-nothing, NaN, ends the game)."""
    dn = np.where(np.isnan(do_nothing_risk), np.inf, do_nothing_risk)[:, None]
    with np.errstate(invalid="ignore"):
        return np.isfinite(risks) & (risks < dn)


def resolves(risks: np.ndarray, do_nothing_risk: np.ndarray) -> np.ndarray:
    """(n, a) bool: the action beats do-nothing and leaves no line overloaded (risk < 1)."""
    with np.errstate(invalid="ignore"):
        return beats_do_nothing(risks, do_nothing_risk) & (risks < RESOLVED_RISK)


def soft_targets(risks: np.ndarray, do_nothing_risk: np.ndarray, temperature: float) -> tuple[np.ndarray, np.ndarray]:
    """Targets ``softmax(-risk / T)`` over the actions that beat do-nothing (0 elsewhere), and the (n,) mask of
    states that have at least one such action (rows of skipped states are all zero)."""
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    ok = beats_do_nothing(risks, do_nothing_risk)
    z = np.where(ok, -np.nan_to_num(risks, nan=0.0).astype(np.float64) / temperature, -np.inf)
    has = ok.any(axis=1)
    z_max = np.where(has, np.max(z, axis=1, initial=-np.inf), 0.0)[:, None]
    e = np.where(ok, np.exp(z - z_max), 0.0)
    total = e.sum(axis=1, keepdims=True)
    return (e / np.where(total > 0, total, 1.0)).astype(np.float32), has


def hit_rate(scores: np.ndarray, resolved: np.ndarray, k: int) -> float:
    """Fraction of states (rows) whose top-``k`` scores (ties in table order) include a resolving action."""
    if scores.shape != resolved.shape:
        raise ValueError(f"scores {scores.shape} and resolved {resolved.shape} differ in shape")
    if len(scores) == 0:
        return float("nan")
    hits = [bool(resolved[i, top_k(scores[i], k)].any()) for i in range(len(scores))]
    return float(np.mean(hits))


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, val) state indices from a seeded permutation; at least one state on each side when val > 0."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = 0 if val_fraction == 0 else min(n - 1, max(1, round(n * val_fraction)))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


# ---------------------------------------------------------------------------------------------------------------
# Training (torch) and evaluation (the shipped numpy forward pass)
# ---------------------------------------------------------------------------------------------------------------
def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return -(target * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()


def fit(net: PolicyNet, x: np.ndarray, y: np.ndarray, epochs: int, lr: float, val=None) -> dict[str, list[float]]:
    """Full-batch Adam on the soft cross-entropy; per-epoch train (and val) losses."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    xv, yv = (torch.from_numpy(val[0]), torch.from_numpy(val[1])) if val is not None and len(val[0]) else (None, None)
    losses: dict[str, list[float]] = {"train": [], "val": []}
    for _ in range(epochs):
        opt.zero_grad()
        loss = soft_cross_entropy(net(xt), yt)
        loss.backward()
        opt.step()
        losses["train"].append(round(loss.item(), 6))
        if xv is not None:
            with torch.no_grad():
                losses["val"].append(round(float(soft_cross_entropy(net(xv), yv)), 6))
    return losses


def evaluate(policy: MLPPolicy, features: np.ndarray, resolved: np.ndarray) -> dict[str, dict[str, float]]:
    """Top-k hit rates of the policy, of table order and of an oracle on one set of states."""
    table = np.broadcast_to(-np.arange(resolved.shape[1], dtype=np.float64), resolved.shape)
    logits = policy.logits(features).astype(np.float64)
    out = {
        "policy": {f"top{k}": hit_rate(logits, resolved, k) for k in HIT_KS},
        "table_order": {f"top{k}": hit_rate(table, resolved, k) for k in HIT_KS},
        "oracle": {f"top{k}": float(resolved.any(axis=1).mean()) if len(resolved) else float("nan") for k in HIT_KS},
    }
    return out


def pretrain(
    labels_path: str | Path | Sequence[str | Path],
    out_path: str | Path,
    hidden: Sequence[int] = (64, 64, 64),
    epochs: int = 1000,
    lr: float = 1e-3,
    temperature: float = 0.02,
    val_fraction: float = 0.2,
    seed: int = 10000,
) -> dict:
    """Fit the policy on ``labels_path``, write ``out_path`` (weights.npz) and ``pretrain_report.json`` next to it.

    Args:
        labels_path: ``labels.npz`` of ``training.action_set`` (or ``training.labels``), or several, concatenated.
        out_path: where to write the weights (``PolicyNet.export_npz`` layout).
        hidden: the three hidden layer widths.
        epochs: full-batch Adam steps.
        lr: Adam learning rate.
        temperature: T of the target ``softmax(-risk / T)``; small T → nearly one-hot on the best action.
        val_fraction: share of the states held out for the report (0: none).
        seed: seeds the split and the network initialisation.

    Returns:
        The report (also written as JSON): split sizes, losses, hit rates on the held-out and training states.
    """
    if epochs < 1 or lr <= 0:
        raise ValueError(f"epochs must be >= 1 and lr > 0, got {epochs} and {lr}")
    start = time.time()
    paths = [Path(labels_path)] if isinstance(labels_path, (str, Path)) else [Path(p) for p in labels_path]
    labels = load_label_files(paths)
    feats, risks, dn = labels["features"], labels["risks"], labels["do_nothing_risk"]
    targets, has_target = soft_targets(risks, dn, temperature)
    train, val = split_indices(len(feats), val_fraction, seed)
    fit_train, fit_val = train[has_target[train]], val[has_target[val]]
    if len(fit_train) == 0:
        names = ", ".join(map(str, paths))
        raise ValueError(f"{names}: no training state has an action that beats do-nothing; nothing to learn")

    torch.manual_seed(seed)
    mean, std = normalisation_stats(feats[train])
    net = PolicyNet(feats.shape[1], risks.shape[1], tuple(hidden), mean, std)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny matrices: extra threads only add sync cost (100x slower on a busy 2-core box)
    try:
        losses = fit(net, feats[fit_train], targets[fit_train], epochs, lr, (feats[fit_val], targets[fit_val]))
    finally:
        torch.set_num_threads(threads)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    net.export_npz(out_path)

    policy = MLPPolicy({k: v for k, v in net.to_params().items()}, attributes=[])
    resolved = resolves(risks, dn)
    report = {
        "labels": str(paths[0]) if len(paths) == 1 else [str(p) for p in paths],
        "labels_sha256": sha256(paths[0]) if len(paths) == 1 else [sha256(p) for p in paths],
        "weights": str(out_path),
        "commit": git_commit(),
        "settings": {"hidden": list(hidden), "epochs": epochs, "lr": lr, "temperature": temperature,
                     "val_fraction": val_fraction, "seed": seed},
        "n_states": int(len(feats)), "n_actions": int(risks.shape[1]), "n_features": int(feats.shape[1]),
        "n_train": int(len(train)), "n_val": int(len(val)),
        "n_skipped": {"train": int(len(train) - len(fit_train)), "val": int(len(val) - len(fit_val))},
        "final_loss": {k: (v[-1] if v else None) for k, v in losses.items()},
        "hit_rate": {"val": evaluate(policy, feats[val], resolved[val]),
                     "train": evaluate(policy, feats[train], resolved[train])},
        "losses": losses,
        "wall_seconds": round(time.time() - start, 2),
    }  # fmt: skip
    (out_path.parent / REPORT_NAME).write_text(json.dumps(report, indent=2) + "\n")
    return report


# ---------------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------------
def summary_table(report: dict) -> str:
    """Hit rates per split and ranking, as aligned text."""
    cols = [f"top{k}" for k in HIT_KS]
    lines = [f"{'split':<6} {'ranking':<12} " + " ".join(f"{c:>6}" for c in cols)]
    for split in ("val", "train"):
        n = report[f"n_{split}"]
        for name, rates in report["hit_rate"][split].items():
            lines.append(f"{split:<6} {name:<12} " + " ".join(f"{rates[c]:>6.3f}" for c in cols) + f"   (n={n})")
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    class Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
        pass

    p = argparse.ArgumentParser(description=__doc__, formatter_class=Formatter)
    p.add_argument(
        "--labels", type=Path, nargs="+", required=True,
        help="labels.npz written by training.action_set or training.labels; several are concatenated",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="weights.npz to write; pretrain_report.json goes beside")
    p.add_argument(
        "--hidden", type=int, nargs=3, default=[64, 64, 64], metavar="H", help="the three hidden layer widths"
    )
    p.add_argument("--epochs", type=int, default=1000, help="full-batch Adam steps")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    p.add_argument("--temperature", type=float, default=0.02, help="T of the target softmax(-risk/T); small: greedy")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of states held out for the report")
    p.add_argument("--seed", type=int, default=10000, help="seeds the train/val split and the initial weights")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    ns = parse_args(argv)
    try:
        report = pretrain(ns.labels, ns.out, ns.hidden, ns.epochs, ns.lr, ns.temperature, ns.val_fraction, ns.seed)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report["command"] = command_line()
    (ns.out.parent / REPORT_NAME).write_text(json.dumps(report, indent=2) + "\n")
    if ns.json:
        print(json.dumps({k: v for k, v in report.items() if k != "losses"}, indent=2))
        return 0
    print(summary_table(report))
    loss = report["final_loss"]
    print(f"final loss train {loss['train']}, val {loss['val']}; {report['wall_seconds']} s; wrote {ns.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
