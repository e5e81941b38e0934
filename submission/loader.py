"""Find the model folder that matches a grid and build the agent from it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .actions import ActionTable
from .agent import SASAgent
from .policy import build_policy
from .signature import grid_signature

MODELS_DIR = "models"


class UnsupportedGridError(ValueError):
    """No bundled model was built for this grid."""


def read_config(model_dir: Path) -> dict:
    path = Path(model_dir) / "config.json"
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from exc
    for key in ("grid_signature", "table"):
        if key not in config:
            raise ValueError(f"{path} lacks the key {key!r}")
    return config


def supported_models(root: Path) -> dict[str, dict]:
    """Model folder name -> its config, for every folder under ``root/models`` with a config.json."""
    models = Path(root) / MODELS_DIR
    return {d.name: read_config(d) for d in sorted(models.iterdir()) if (d / "config.json").is_file()}


def find_model(action_space: Any, root: Path) -> Path:
    """The model folder whose grid signature matches ``action_space``'s grid."""
    signature = grid_signature(action_space)
    models = supported_models(root)
    for name, config in models.items():
        if config["grid_signature"] == signature:
            return Path(root) / MODELS_DIR / name
    listed = ", ".join(f"{n} ({c['grid_signature']})" for n, c in models.items()) or "none"
    raise UnsupportedGridError(
        f"this submission has no model for grid {signature} ({len(action_space.name_sub)} substations, "
        f"{len(action_space.name_line)} lines); supported grids: {listed}"
    )


def load_agent(action_space: Any, model_dir: Path, overrides: dict | None = None) -> SASAgent:
    """Build the agent from one model folder; ``overrides`` replace config keys (e.g. ``{"k": 10}``)."""
    model_dir = Path(model_dir)
    config = {**read_config(model_dir), **(overrides or {})}
    table = ActionTable(model_dir / config["table"], action_space)
    policy = build_policy(config, model_dir, len(table))
    return SASAgent(action_space, table, policy, config)


def make_agent(env: Any, this_directory_path: str | Path) -> SASAgent:
    """Codalab's entry point: the SAS agent for the grid of ``env``."""
    return load_agent(env.action_space, find_model(env.action_space, Path(this_directory_path)))
