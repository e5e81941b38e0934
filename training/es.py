"""OpenAI evolution strategies, the optimiser of the paper's Algorithm 1 (Salimans et al. 2017; SAS section 4.3).

The pieces, each small and pure where it can be:

- ``SharedNoiseTable``: one seeded float32 table of N(0, 1) noise, built once by the learner; Ray workers get the
  same array from the object store (``SharedNoiseTable.wrap``, no copy), so the learner and the workers exchange
  noise *indices*, never noise vectors.
- mirrored sampling: each noise index ``i`` is evaluated twice, at ``θ + σε_i`` and ``θ − σε_i`` (``perturb``).
- ``centered_ranks``: fitness shaping; returns become ranks in [-0.5, 0.5], so the update ignores the scale of
  the reward and outlier episodes.
- ``es_gradient``: the estimate ``g`` of the gradient of expected (rank-shaped) return.
- ``Adam``: the optimiser behind a tiny ``update(theta, g)`` interface, with L2 weight decay as in OpenAI's code.

Sign convention, stated once: **ES maximises return.** ``es_gradient`` returns an *ascent* direction ``g``
(moving θ along ``g`` increases return). ``Adam.update(theta, g)`` ascends ``g``: internally it minimises the
loss whose gradient is ``-g + l2coeff * θ``, exactly OpenAI's ``optimizer.update(-g + l2coeff * theta)``.

Everything is deterministic given seeds.
"""

from __future__ import annotations

import numpy as np

_BATCH = 500  # noise rows stacked per matrix product in es_gradient; bounds memory for large θ


class SharedNoiseTable:
    """A seeded float32 table of standard Gaussian noise; ``get(i, dim)`` is the noise vector of index ``i``."""

    def __init__(self, size: int, seed: int) -> None:
        """
        Args:
            size: number of float32 entries (OpenAI uses 250M ≈ 1 GB; tests use thousands). Must exceed every
                ``dim`` it is asked for.
            seed: seed of the generator; the same ``(size, seed)`` gives the same table on every machine.
        """
        if size <= 0:
            raise ValueError(f"noise table size must be positive, got {size}")
        self.size = int(size)
        self.seed = int(seed)
        self.noise = np.random.default_rng(seed).standard_normal(self.size, dtype=np.float32)

    @classmethod
    def wrap(cls, noise: np.ndarray, seed: int) -> SharedNoiseTable:
        """A table over an existing float32 array (e.g. a read-only one from Ray's object store), not copied.

        Args:
            noise: the 1-D float32 table built by ``SharedNoiseTable(size, seed)``.
            seed: the seed it was built from (recorded, not used).
        """
        if noise.dtype != np.float32 or noise.ndim != 1 or noise.size == 0:
            raise ValueError(f"noise must be a non-empty 1-D float32 array, got {noise.dtype} of shape {noise.shape}")
        table = cls.__new__(cls)
        table.size, table.seed, table.noise = int(noise.size), int(seed), noise
        return table

    def get(self, index: int, dim: int) -> np.ndarray:
        """The noise vector ``ε`` of ``index``: a read-only float32 view of ``dim`` entries."""
        if not 0 <= index <= self.size - dim:
            raise IndexError(f"noise index {index} with dim {dim} runs past the table (size {self.size})")
        view = self.noise[index : index + dim]
        view.flags.writeable = False
        return view

    def sample_index(self, rng: np.random.Generator, dim: int) -> int:
        """A uniformly random valid start index for a ``dim``-long vector."""
        if dim > self.size:
            raise ValueError(f"dim {dim} exceeds the noise table size {self.size}; build a larger table")
        return int(rng.integers(0, self.size - dim + 1))


def perturb(theta: np.ndarray, noise: SharedNoiseTable, index: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The mirrored pair ``(θ + σε, θ − σε)`` for noise ``index``, as float32."""
    theta = _check_theta(theta)
    eps = noise.get(index, theta.size)
    step = np.float32(sigma) * eps
    return theta + step, theta - step


def centered_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks of ``x`` over all its entries, mapped linearly to [-0.5, 0.5]; same shape as ``x``, float32.

    As OpenAI's ``compute_centered_ranks``: ``rank / (n - 1) - 0.5`` with ranks 0 … n-1 over the flattened array.
    One deliberate difference: tied values share their average rank (OpenAI breaks ties by sort order), so a
    mirrored pair with equal returns contributes exactly nothing to the gradient.
    """
    x = np.asarray(x, dtype=np.float64)
    flat = x.ravel()
    n = flat.size
    if n <= 1:
        return np.zeros(x.shape, np.float32)
    order = np.argsort(flat, kind="stable")
    ranks = np.empty(n, dtype=np.float64)
    ranks[order] = np.arange(n, dtype=np.float64)
    # average the ranks within each group of equal values
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    ranks = sums[inverse] / counts[inverse]
    return (ranks / (n - 1) - 0.5).reshape(x.shape).astype(np.float32)


def es_gradient(
    returns_pos: np.ndarray,
    returns_neg: np.ndarray,
    noise_indices: np.ndarray,
    noise_table: SharedNoiseTable,
    sigma: float,
    dim: int,
) -> np.ndarray:
    """Mirrored-sampling ES estimate of the gradient of expected return (ascent direction), float32 of ``dim``.

    With ``R = centered_ranks([[r⁺_1, r⁻_1], …, [r⁺_n, r⁻_n]])`` (ranked together over all 2n returns)::

        g = Σ_i (R⁺_i − R⁻_i) ε_i / (2 n σ)

    the estimator of Salimans et al. (Algorithm 1: ``1/(Nσ) Σ F_j ε_j`` over ``N = 2n`` mirrored samples).
    OpenAI's code omits the ``1/σ`` (it is absorbed in the step size); Adam is nearly scale-invariant, so the two
    differ only in how weight decay balances against ``g``.
    """
    r_pos = np.asarray(returns_pos, dtype=np.float64)
    r_neg = np.asarray(returns_neg, dtype=np.float64)
    idx = np.asarray(noise_indices)
    if r_pos.ndim != 1 or r_pos.shape != r_neg.shape or r_pos.shape != idx.shape or r_pos.size == 0:
        raise ValueError(
            f"returns_pos, returns_neg and noise_indices must be equal-length 1-D arrays, "
            f"got shapes {r_pos.shape}, {r_neg.shape}, {idx.shape}"
        )
    if not (np.all(np.isfinite(r_pos)) and np.all(np.isfinite(r_neg))):
        raise ValueError("episode returns must be finite")
    if sigma <= 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    ranks = centered_ranks(np.stack([r_pos, r_neg], axis=1))
    weights = (ranks[:, 0] - ranks[:, 1]).astype(np.float32)
    g = np.zeros(dim, dtype=np.float32)
    for start in range(0, idx.size, _BATCH):
        rows = np.stack([noise_table.get(int(i), dim) for i in idx[start : start + _BATCH]])
        g += weights[start : start + _BATCH] @ rows
    return g / np.float32(2 * idx.size * sigma)


class Adam:
    """Adam (Kingma & Ba 2015) on a flat float32 θ, with OpenAI-ES's L2 weight decay; state is plain arrays."""

    def __init__(
        self,
        dim: int,
        lr: float = 0.01,
        beta1: float = 0.9,
        beta2: float = 0.999,
        eps: float = 1e-8,
        l2coeff: float = 0.0,
    ) -> None:
        """
        Args:
            dim: length of θ.
            lr: step size.
            beta1, beta2: decay rates of the first and second moment estimates.
            eps: added to the root second moment to avoid division by zero.
            l2coeff: L2 weight decay; the loss gradient is ``-g + l2coeff * θ`` (OpenAI ES uses 0.005).
        """
        if dim <= 0 or lr <= 0 or not (0 <= beta1 < 1 and 0 <= beta2 < 1) or eps <= 0 or l2coeff < 0:
            raise ValueError(
                f"bad Adam settings: dim={dim}, lr={lr}, betas=({beta1}, {beta2}), eps={eps}, l2coeff={l2coeff}"
            )
        self.dim, self.lr, self.beta1, self.beta2, self.eps, self.l2coeff = dim, lr, beta1, beta2, eps, l2coeff
        self.m = np.zeros(dim, dtype=np.float32)
        self.v = np.zeros(dim, dtype=np.float32)
        self.t = 0

    def step(self, loss_grad: np.ndarray) -> np.ndarray:
        """The (minimising) Adam step for ``loss_grad``; advances the moments. Bias correction as OpenAI's code."""
        loss_grad = np.asarray(loss_grad, dtype=np.float32)
        if loss_grad.shape != (self.dim,):
            raise ValueError(f"gradient must have shape ({self.dim},), got {loss_grad.shape}")
        self.t += 1
        a = self.lr * np.sqrt(1 - self.beta2**self.t) / (1 - self.beta1**self.t)
        self.m = self.beta1 * self.m + (1 - self.beta1) * loss_grad
        self.v = self.beta2 * self.v + (1 - self.beta2) * loss_grad * loss_grad
        return (-a * self.m / (np.sqrt(self.v) + self.eps)).astype(np.float32)

    def update(self, theta: np.ndarray, g: np.ndarray) -> np.ndarray:
        """New θ after one step that *ascends* the ES gradient ``g`` with weight decay; ``theta`` is not modified."""
        theta = _check_theta(theta)
        if theta.shape != (self.dim,):
            raise ValueError(f"theta must have shape ({self.dim},), got {theta.shape}")
        g = np.asarray(g, dtype=np.float32)
        return theta + self.step(-g + np.float32(self.l2coeff) * theta)

    def state_dict(self) -> dict[str, np.ndarray]:
        """Moments and step count as arrays (for ``np.savez`` checkpoints)."""
        return {"m": self.m.copy(), "v": self.v.copy(), "t": np.array(self.t, dtype=np.int64)}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore what ``state_dict`` returned."""
        m = np.asarray(state["m"], dtype=np.float32)
        v = np.asarray(state["v"], dtype=np.float32)
        if m.shape != (self.dim,) or v.shape != (self.dim,):
            raise ValueError(f"Adam state has shapes m{m.shape}, v{v.shape}; this optimiser has dim {self.dim}")
        self.m, self.v, self.t = m.copy(), v.copy(), int(state["t"])


def _check_theta(theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta)
    if theta.dtype != np.float32 or theta.ndim != 1:
        raise ValueError(f"theta must be a 1-D float32 vector, got {theta.dtype} of shape {theta.shape}")
    return theta
