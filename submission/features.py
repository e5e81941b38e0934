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


def check_spec(attributes: Sequence[str], obs: Any) -> None:
    """Raise a clear error naming any attribute the observation does not have."""
    missing = [a for a in attributes if not hasattr(obs, a)]
    if missing:
        raise ValueError(f"feature spec names observation attributes that do not exist: {missing}")


def extract(obs: Any, attributes: Sequence[str]) -> np.ndarray:
    """The feature vector of ``obs``: the listed attributes, flattened and concatenated, as float32."""
    parts = [np.asarray(getattr(obs, a), dtype=np.float32).ravel() for a in attributes]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.float32)
