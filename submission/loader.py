"""Find the model folder that matches a grid, check every file in it, and build the agent from it.

Everything is checked here, when the agent is built: a broken model folder fails with an error naming the file
and what is wrong with it, instead of an agent that falls back to do-nothing at every step of the episode.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from .actions import ActionTable
from .agent import SASAgent
from .config import ModelError, validate_config
from .policy import build_policy
from .screen import Screen
from .signature import grid_signature
from .threat import Opponent

logger = logging.getLogger(__name__)

MODELS_DIR = "models"


class UnsupportedGridError(ValueError):
    """No bundled model was built for this grid."""


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"cannot read {path}: {exc}") from exc


def read_config(model_dir: Path) -> dict:
    """The folder's config.json as written (no defaults filled in), after checking every key in it."""
    path = Path(model_dir) / "config.json"
    config = _read_json(path)
    validate_config(config, path)
    return config


def supported_models(root: Path) -> dict[str, dict]:
    """Model folder name -> its config, for every folder under ``root/models`` with a config.json."""
    models = Path(root) / MODELS_DIR
    if not models.is_dir():
        raise ModelError(f"{models} does not exist: the submission ships no model folder")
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


def check_manifest(model_dir: Path) -> dict:
    """MANIFEST.json must be there: it says which commands, commit and data produced the folder's files."""
    path = Path(model_dir) / "MANIFEST.json"
    if not path.is_file():
        raise ModelError(f"{path} is missing: every model folder records how its files were produced")
    manifest = _read_json(path)
    if not isinstance(manifest, dict) or not manifest:
        raise ModelError(f"{path}: expected a non-empty JSON object of stages, found {manifest!r}")
    return manifest


def load_agent(
    action_space: Any, model_dir: Path, overrides: dict | None = None, parameters: Any = None, opponent: Any = None
) -> SASAgent:
    """Build the agent from one model folder; ``overrides`` replace config keys (e.g. ``{"k": 10}``).

    ``parameters`` are the environment's grid2op Parameters: their ``MAX_SIMULATE_PER_STEP`` and
    ``MAX_SIMULATE_PER_EPISODE`` bound the agent's simulate budget. ``opponent``: the environment's
    (:meth:`Opponent.from_env`), for config ``guard_limit``.
    """
    model_dir = Path(model_dir)
    path = model_dir / "config.json"
    raw = {**read_config(model_dir), **(overrides or {})}
    config = validate_config(raw, f"{path} (with overrides {overrides})" if overrides else path)
    check_manifest(model_dir)
    table = ActionTable(model_dir / config["table"], action_space)
    policy = build_policy(config, model_dir, len(table), action_space)
    limits = tuple(getattr(parameters, name, None) for name in ("MAX_SIMULATE_PER_STEP", "MAX_SIMULATE_PER_EPISODE"))
    screen = Screen.build(action_space, table.actions, parameters) if config["screen"] else None
    if config["guard_limit"] is not None and (opponent is None or screen is None):
        why = "no screen" if opponent is not None else "no attacking WeightedRandomOpponent in this environment"
        logger.warning("%s: guard_limit is set but the guard stays off (%s)", model_dir.name, why)
    return SASAgent(action_space, table, policy, config, limits, screen, opponent)


def make_agent(env: Any, this_directory_path: str | Path) -> SASAgent:
    """Codalab's entry point: the SAS agent for the grid of ``env``, every file of its model checked."""
    model = find_model(env.action_space, Path(this_directory_path))
    opponent = Opponent.from_env(env)
    return load_agent(env.action_space, model, parameters=getattr(env, "parameters", None), opponent=opponent)
