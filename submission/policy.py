"""The policy that proposes the action set (paper section 4.2-4.3): scores over the action table, top-K.

Two modes, named by ``"policy"`` in config.json:

- ``"table-order"``: no network; the table's own order is the ranking (the paper's K = N case when K is the
  table size).
- ``"learned"``: the four-layer ReLU network of section 5.2, as a numpy forward pass from ``weights.npz``
  (``mean``/``std`` normalise the features; ``W0, b0 … W3, b3`` are the layers; the output is a softmax over
  the table). Training (``training/model.py``) writes the same arrays from torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .features import extract

N_LAYERS = 4


def top_k(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest scores, best first; ties keep table order (stable)."""
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    return order[: max(0, int(k))]


class TableOrderPolicy:
    """Ranks the table by its own order (index 0 first)."""

    def __init__(self, n_actions: int) -> None:
        self._scores = -np.arange(n_actions, dtype=np.float64)

    def scores(self, obs: Any) -> np.ndarray:
        return self._scores


class MLPPolicy:
    """Numpy forward pass of the policy network: probabilities over the action table."""

    def __init__(self, params: dict[str, np.ndarray], attributes: Sequence[str]) -> None:
        self.attributes = list(attributes)
        self.set_params(params)

    def set_params(self, params: dict[str, np.ndarray]) -> None:
        """Replace the parameters (ES sets θ + σε here); shapes are checked layer by layer."""
        needed = ["mean", "std"] + [f"{p}{i}" for i in range(N_LAYERS) for p in ("W", "b")]
        missing = [k for k in needed if k not in params]
        if missing:
            raise ValueError(f"policy weights miss arrays {missing}")
        self.mean = np.asarray(params["mean"], dtype=np.float32)
        self.std = np.asarray(params["std"], dtype=np.float32)
        self.layers = [
            (np.asarray(params[f"W{i}"], dtype=np.float32), np.asarray(params[f"b{i}"], dtype=np.float32))
            for i in range(N_LAYERS)
        ]
        width = self.mean.shape[0]
        for i, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise ValueError(f"policy layer {i} has shapes W{w.shape}, b{b.shape}; expected W({width}, n), b(n,)")
            width = w.shape[1]
        self.n_actions = width

    def logits(self, features: np.ndarray) -> np.ndarray:
        x = (np.asarray(features, dtype=np.float32) - self.mean) / self.std
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < N_LAYERS - 1:
                x = np.maximum(x, 0.0)
        return x

    def scores(self, obs: Any) -> np.ndarray:
        z = self.logits(extract(obs, self.attributes)).astype(np.float64)
        z = np.exp(z - z.max())
        return z / z.sum()


def load_params(path: Path) -> dict[str, np.ndarray]:
    """Load ``weights.npz`` without pickle."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def build_policy(config: dict, model_dir: Path, n_actions: int) -> TableOrderPolicy | MLPPolicy:
    """The policy named by ``config["policy"]``, checked against the table size."""
    mode = config.get("policy", "table-order")
    if mode == "table-order":
        return TableOrderPolicy(n_actions)
    if mode != "learned":
        raise ValueError(f"config 'policy' must be 'table-order' or 'learned', not {mode!r}")
    path = Path(model_dir) / config.get("weights", "weights.npz")
    if not path.is_file():
        raise FileNotFoundError(f"config says policy 'learned' but {path} does not exist")
    policy = MLPPolicy(load_params(path), config["features"])
    if policy.n_actions != n_actions:
        raise ValueError(f"{path} scores {policy.n_actions} actions but the table has {n_actions}")
    return policy
