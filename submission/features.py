"""Observation features for the policy network (paper section 5.2: the observation, flattened).

The spec in ``config.json`` lists observation attributes; the feature vector is their concatenation as float32,
in that order. Normalisation statistics live with the weights (``weights.npz``), not here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

DEFAULT_ATTRIBUTES = (
    "rho",
    "line_status",
    "topo_vect",
    "load_p",
    "prod_p",
    "time_before_cooldown_line",
    "time_before_cooldown_sub",
    "time_next_maintenance",
)


#: the observation attributes a feature spec may name, by what they are indexed over
_PER = {
    "n_line": (
        "rho", "line_status", "timestep_overflow", "time_before_cooldown_line", "time_next_maintenance",
        "duration_next_maintenance", "p_or", "q_or", "v_or", "a_or", "p_ex", "q_ex", "v_ex", "a_ex",
    ),
    "n_gen": (
        "prod_p", "prod_q", "prod_v", "gen_p", "gen_q", "gen_v", "target_dispatch", "actual_dispatch",
        "gen_margin_up", "gen_margin_down",
    ),
    "n_load": ("load_p", "load_q", "load_v"),
    "n_sub": ("time_before_cooldown_sub",),
    "dim_topo": ("topo_vect",),
}  # fmt: skip
_SCALARS = ("month", "day", "hour_of_day", "minute_of_hour", "day_of_week")


def attribute_sizes(grid: Any) -> dict[str, int]:
    """Length of each supported attribute's vector on ``grid`` (an action or observation space)."""
    sizes = {name: int(getattr(grid, dim)) for dim, names in _PER.items() for name in names}
    return sizes | {name: 1 for name in _SCALARS}


def spec_width(attributes: Sequence[str], grid: Any) -> int:
    """The feature vector's length for ``attributes`` on ``grid``; a clear error for any unsupported name."""
    sizes = attribute_sizes(grid)
    unknown = [a for a in attributes if a not in sizes]
    if unknown:
        raise ValueError(f"unknown feature name(s) {unknown}; supported observation attributes: {sorted(sizes)}")
    return sum(sizes[a] for a in attributes)


def extract(obs: Any, attributes: Sequence[str]) -> np.ndarray:
    """The feature vector of ``obs``: the listed attributes, flattened and concatenated, as float32."""
    parts = [np.asarray(getattr(obs, a), dtype=np.float32).ravel() for a in attributes]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
