"""The action-space table of SAS (paper section 4.2): a fixed list of unitary topology actions.

Actions are stored as ``act.as_serializable_dict()`` dicts (element names, not vectors, so a table survives
grid2op version changes) together with the grid signature they were built for. Every action is rebuilt with
``env.action_space(d)`` and checked when the agent is built; a bad entry is reported by its index.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .config import ModelError
from .rules import sub_slices
from .signature import grid_signature

TABLE_FORMAT = "sas-action-table/1"


class ActionTableError(ModelError):
    """The stored table does not fit the grid it is loaded on, or one of its entries is malformed."""


def save_table(path: Path, action_dicts: list[dict], action_space: Any, meta: dict | None = None) -> None:
    """Write a table of serialisable action dicts for the grid of ``action_space``."""
    import grid2op  # only for the version stamp

    doc = {
        "format": TABLE_FORMAT,
        "grid_signature": grid_signature(action_space),
        "grid2op_version": grid2op.__version__,
        "n_actions": len(action_dicts),
        "meta": meta or {},
        "actions": action_dicts,
    }
    Path(path).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def read_table(path: Path) -> dict:
    """Parse a table file and check its top-level structure; the actions themselves are checked on load."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ActionTableError(f"cannot read the action table {path}: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != TABLE_FORMAT:
        raise ActionTableError(f"{path} is not an action table of format {TABLE_FORMAT!r}")
    if not isinstance(doc.get("actions"), list):
        raise ActionTableError(f"{path} has no list under 'actions'")
    if doc.get("n_actions", len(doc["actions"])) != len(doc["actions"]):
        raise ActionTableError(f"{path}: 'n_actions' says {doc['n_actions']} but 'actions' holds {len(doc['actions'])}")
    if not doc["actions"]:
        raise ActionTableError(f"{path}: the table holds no action")
    return doc


class ActionTable:
    """The table's grid2op actions, in table order; ``table[i]`` is the i-th action."""

    def __init__(self, path: Path, action_space: Any) -> None:
        doc = read_table(path)
        expected = grid_signature(action_space)
        if doc.get("grid_signature") != expected:
            raise ActionTableError(
                f"{path} was built for grid {doc.get('grid_signature')!r}, but this environment's grid is "
                f"{expected!r}: use the table built for this grid"
            )
        self.path = Path(path)
        self.meta = doc.get("meta", {})
        self.dicts: list[dict] = doc["actions"]
        self.actions = [self._build(i, d, action_space) for i, d in enumerate(self.dicts)]
        self.sub_slices = sub_slices(np.asarray(action_space.sub_info))
        self.sub_ids = np.empty(len(self.actions), dtype=np.int64)
        self.targets: list[np.ndarray] = []
        for i, action in enumerate(self.actions):
            self.sub_ids[i], target = self._topology_of(i, action)
            self.targets.append(target)
        self._check_unique()

    def _check_unique(self) -> None:
        """Two entries setting the same buses on the same substation waste a slot of the action set."""
        first: dict[tuple, int] = {}
        duplicates = []
        for i, (sub, target) in enumerate(zip(self.sub_ids, self.targets, strict=True)):
            key = (int(sub), tuple(int(x) for x in target))
            if key in first:
                duplicates.append(f"{i} repeats {first[key]}")
            first.setdefault(key, i)
        if duplicates:
            shown = ", ".join(duplicates[:5]) + (" ..." if len(duplicates) > 5 else "")
            raise ActionTableError(f"{self.path}: {len(duplicates)} duplicate action(s): {shown}")

    def _build(self, index: int, action_dict: Any, action_space: Any) -> Any:
        if not isinstance(action_dict, dict) or not action_dict:
            raise ActionTableError(f"{self.path}: action {index} is not a non-empty dict: {action_dict!r}")
        try:
            action = action_space(action_dict)
        except Exception as exc:  # grid2op raises many types for bad dicts
            raise ActionTableError(f"{self.path}: action {index} cannot be built: {exc}") from exc
        ambiguous, why = action.is_ambiguous()
        if ambiguous:
            raise ActionTableError(f"{self.path}: action {index} is ambiguous on this grid: {why}")
        return action

    def _topology_of(self, index: int, action: Any) -> tuple[int, np.ndarray]:
        """The one substation a table action sets, and its bus targets there (0: no change)."""
        if set(self.dicts[index]) != {"set_bus"}:
            raise ActionTableError(
                f"{self.path}: action {index} is not a pure set_bus topology action: keys {sorted(self.dicts[index])}"
            )
        set_bus = np.asarray(action.set_bus)
        subs = [s for s, where in enumerate(self.sub_slices) if np.any(set_bus[where] != 0)]
        if len(subs) != 1:
            raise ActionTableError(f"{self.path}: action {index} sets buses on {len(subs)} substations, not one")
        return subs[0], set_bus[self.sub_slices[subs[0]]].astype(np.int64)

    def __len__(self) -> int:
        return len(self.actions)

    def __getitem__(self, index: int) -> Any:
        return self.actions[index]
