"""The policy network in torch, mirroring ``submission/policy.py`` (paper section 5.2: four fully connected layers).

``PolicyNet`` computes exactly what ``submission.policy.MLPPolicy`` computes: ``x = (f - mean) / std``, then
``Linear → ReLU → Linear → ReLU → Linear → ReLU → Linear``, logits over the action table (the softmax is applied
by the consumer). It exports to the submission's array layout (``weights.npz``):

- ``mean``, ``std``: float32, shape ``(n_features,)`` — normalisation statistics, not trained;
- ``W{i}``: float32, shape ``(in, out)`` (= ``linear.weight.T``), ``b{i}``: float32, shape ``(out,)``.

ES (``training/es.py``) works on one flat float32 vector θ. Its order is fixed and documented here once:
``W0, b0, W1, b1, W2, b2, W3, b3``, each flattened C-order *in the submission's layout* (``W`` as ``(in, out)``).
``mean``/``std`` are not part of θ. ``flat_to_params`` reads the same order with numpy only, so rollout workers
need no torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

N_LAYERS = 4
STD_FLOOR = 1e-3


def _param_names() -> list[str]:
    """Names of the trained arrays, in θ order."""
    return [f"{p}{i}" for i in range(N_LAYERS) for p in ("W", "b")]


def normalisation_stats(features: np.ndarray, std_floor: float = STD_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and std of a ``(n_samples, n_features)`` matrix, as float32.

    A feature whose std is below ``std_floor`` (constant features: line status, topology at reference) gets std 1,
    so normalising neither divides by ~0 nor blows a tiny deviation up to a huge input.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"features must be a non-empty (n_samples, n_features) matrix, got shape {x.shape}")
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    std = np.where(std < std_floor, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


def flat_to_params(theta: np.ndarray, template: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Numpy-only inverse of ``PolicyNet.get_flat``: split θ into arrays shaped like ``template``.

    ``mean``/``std`` are copied from ``template``; the result can go straight to ``MLPPolicy.set_params``.
    """
    theta = np.asarray(theta)
    if theta.dtype != np.float32 or theta.ndim != 1:
        raise ValueError(f"theta must be a 1-D float32 vector, got {theta.dtype} of shape {theta.shape}")
    n = sum(int(np.prod(template[k].shape)) for k in _param_names())
    if theta.size != n:
        raise ValueError(f"theta has {theta.size} entries but the template's layers need {n}")
    out = {"mean": np.asarray(template["mean"], np.float32), "std": np.asarray(template["std"], np.float32)}
    start = 0
    for k in _param_names():
        shape = template[k].shape
        size = int(np.prod(shape))
        out[k] = theta[start : start + size].reshape(shape).copy()
        start += size
    return out


def params_to_flat(params: dict[str, np.ndarray]) -> np.ndarray:
    """θ (float32, 1-D) from submission-layout arrays, in the documented order."""
    return np.concatenate([np.asarray(params[k], np.float32).ravel() for k in _param_names()])


class PolicyNet(nn.Module):
    """Four-layer ReLU MLP over normalised observation features; outputs logits over the action table."""

    def __init__(
        self,
        n_features: int,
        n_actions: int,
        hidden: Sequence[int] = (256, 256, 256),
        mean: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ) -> None:
        """
        Args:
            n_features: length of the feature vector (``submission.features.extract``).
            n_actions: size of the action table (the output width).
            hidden: widths of the three hidden layers.
            mean: per-feature mean for normalisation; zeros if omitted.
            std: per-feature std for normalisation (must be > 0); ones if omitted.
        """
        super().__init__()
        if len(hidden) != N_LAYERS - 1:
            raise ValueError(f"hidden must give {N_LAYERS - 1} layer widths, got {tuple(hidden)}")
        if n_features <= 0 or n_actions <= 0 or any(h <= 0 for h in hidden):
            raise ValueError(f"layer sizes must be positive: {n_features}, {tuple(hidden)}, {n_actions}")
        mean = np.zeros(n_features, np.float32) if mean is None else np.asarray(mean, np.float32)
        std = np.ones(n_features, np.float32) if std is None else np.asarray(std, np.float32)
        if mean.shape != (n_features,) or std.shape != (n_features,):
            raise ValueError(f"mean/std must have shape ({n_features},), got {mean.shape} and {std.shape}")
        if not np.all(std > 0):
            raise ValueError("std must be strictly positive; build it with normalisation_stats()")
        self.register_buffer("mean", torch.from_numpy(mean.copy()))
        self.register_buffer("std", torch.from_numpy(std.copy()))
        widths = [n_features, *hidden, n_actions]
        self.linears = nn.ModuleList(nn.Linear(widths[i], widths[i + 1]) for i in range(N_LAYERS))

    @property
    def n_features(self) -> int:
        return self.linears[0].in_features

    @property
    def n_actions(self) -> int:
        return self.linears[-1].out_features

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(lin.out_features for lin in self.linears[:-1])

    @property
    def n_params(self) -> int:
        """Length of θ."""
        return sum(p.numel() for p in self.parameters())

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Logits, shape ``(..., n_actions)``, from raw features of shape ``(..., n_features)``."""
        x = (features - self.mean) / self.std
        for i, lin in enumerate(self.linears):
            x = lin(x)
            if i < N_LAYERS - 1:
                x = torch.relu(x)
        return x

    def to_params(self) -> dict[str, np.ndarray]:
        """The arrays of ``weights.npz`` (float32, submission layout: ``W{i}`` is ``(in, out)``)."""
        out = {"mean": self.mean.detach().cpu().numpy().copy(), "std": self.std.detach().cpu().numpy().copy()}
        for i, lin in enumerate(self.linears):
            out[f"W{i}"] = lin.weight.detach().cpu().numpy().T.astype(np.float32).copy()
            out[f"b{i}"] = lin.bias.detach().cpu().numpy().astype(np.float32).copy()
        return out

    @classmethod
    def from_params(cls, params: dict[str, np.ndarray]) -> PolicyNet:
        """Rebuild a network from submission-layout arrays (inverse of ``to_params``)."""
        missing = [k for k in ["mean", "std", *_param_names()] if k not in params]
        if missing:
            raise ValueError(f"params miss arrays {missing}")
        ws = [np.asarray(params[f"W{i}"], np.float32) for i in range(N_LAYERS)]
        net = cls(ws[0].shape[0], ws[-1].shape[1], [w.shape[1] for w in ws[:-1]], params["mean"], params["std"])
        net.set_flat(params_to_flat(params))
        return net

    def export_npz(self, path: str | Path) -> Path:
        """Write ``weights.npz`` (plain arrays, loadable with ``allow_pickle=False``)."""
        path = Path(path)
        np.savez(path, **self.to_params())
        return path

    def get_flat(self) -> np.ndarray:
        """θ as a float32 vector, in the order documented in the module docstring."""
        return params_to_flat(self.to_params())

    def set_flat(self, theta: np.ndarray) -> None:
        """Load θ (float32, length ``n_params``) into the layers."""
        params = flat_to_params(theta, self.to_params())
        with torch.no_grad():
            for i, lin in enumerate(self.linears):
                lin.weight.copy_(torch.from_numpy(np.ascontiguousarray(params[f"W{i}"].T)))
                lin.bias.copy_(torch.from_numpy(params[f"b{i}"]))
