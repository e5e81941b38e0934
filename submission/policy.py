"""The policy that proposes the action set (paper section 4.2-4.3): scores over the action table, top-K.

Two modes, named by ``"policy"`` in config.json:

- ``"table-order"``: no network; the table's own order is the ranking (the paper's K = N case when K is the
  table size).
- ``"learned"``: the four-layer ReLU network of section 5.2, as a numpy forward pass from ``weights.npz``
  (``mean``/``std`` normalise the features; ``W0, b0 … W3, b3`` are the layers; the output is a softmax over
  the table). Training (``training/model.py``) writes the same arrays from torch.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .config import ModelError
from .features import extract, spec_width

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
    """Load ``weights.npz`` without pickle; any unreadable file is a :class:`ModelError` naming it."""
    if not zipfile.is_zipfile(path):
        raise ModelError(f"{path}: not an .npz archive (a zip of .npy arrays, as numpy.savez writes)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as exc:  # numpy raises many kinds for a corrupt archive; none of them names the file
        raise ModelError(f"{path}: not a readable .npz of arrays ({type(exc).__name__}: {exc})") from exc


def check_params(params: dict[str, np.ndarray], n_features: int, n_actions: int, hidden: Any, path: Path) -> None:
    """Names, shapes and values of the policy arrays against the feature spec, the table and ``hidden``.

    Every problem is listed in one :class:`ModelError`: missing or extra arrays, a shape that does not chain
    ``n_features -> hidden... -> n_actions``, non-finite values, and non-positive normalisation std.
    """
    widths = [n_features, *(hidden or [None] * (N_LAYERS - 1)), n_actions]
    expected = {"mean": (n_features,), "std": (n_features,)}
    for i in range(N_LAYERS):
        expected[f"W{i}"], expected[f"b{i}"] = (widths[i], widths[i + 1]), (widths[i + 1],)
    problems = []
    if len(widths) != N_LAYERS + 1:
        problems.append(f"config 'hidden' must list {N_LAYERS - 1} widths, found {list(hidden)}")
    missing, extra = sorted(set(expected) - set(params)), sorted(set(params) - set(expected))
    if missing or extra:
        problems.append(f"arrays expected {sorted(expected)}; missing {missing}, unexpected {extra}")
    for name, shape in expected.items():
        if name not in params:
            continue
        found = np.asarray(params[name]).shape
        if len(found) != len(shape) or any(
            want is not None and want != got for want, got in zip(shape, found, strict=False)
        ):
            wanted = (
                "(" + ", ".join("?" if w is None else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
            )
            problems.append(f"{name} has shape {found}, expected {wanted}")
        elif not np.issubdtype(np.asarray(params[name]).dtype, np.floating):
            problems.append(f"{name} has dtype {np.asarray(params[name]).dtype}, expected floating point")
        elif not np.all(np.isfinite(params[name])):
            problems.append(f"{name} holds {int(np.sum(~np.isfinite(params[name])))} non-finite values")
    if not problems and not np.all(params["std"] > 0):
        problems.append(f"std must be > 0 everywhere; {int(np.sum(params['std'] <= 0))} entries are not")
    if not problems:  # chain the unknown hidden widths
        for i in range(1, N_LAYERS):
            if params[f"W{i}"].shape[0] != params[f"W{i - 1}"].shape[1]:
                problems.append(
                    f"W{i} has {params[f'W{i}'].shape[0]} inputs but W{i - 1} has "
                    f"{params[f'W{i - 1}'].shape[1]} outputs"
                )
    if problems:
        raise ModelError(f"{path}: " + "; ".join(problems))


def build_policy(config: dict, model_dir: Path, n_actions: int, grid: Any) -> TableOrderPolicy | MLPPolicy:
    """The policy named by ``config["policy"]``, its weights checked against the features and the table."""
    if config["policy"] == "table-order":
        return TableOrderPolicy(n_actions)
    path = Path(model_dir) / config["weights"]
    if not path.is_file():
        raise ModelError(f"{Path(model_dir) / 'config.json'}: 'policy' is 'learned' but {path} does not exist")
    try:
        n_features = spec_width(config["features"], grid)
    except ValueError as exc:
        raise ModelError(f"{Path(model_dir) / 'config.json'}: 'features': {exc}") from exc
    params = load_params(path)
    check_params(params, n_features, n_actions, config.get("hidden"), path)
    return MLPPolicy(params, config["features"])
