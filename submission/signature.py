"""Grid signature: the identity of a power grid by its element names and substation layout.

Codalab names the environment folder arbitrarily, so the submission recognises a grid by what it is made of,
not by what it is called. Two grids with the same signature accept the same stored actions.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def grid_layout(action_space: Any) -> dict[str, list]:
    """The names of every element and the number of elements per substation, as plain lists."""
    return {
        "name_sub": [str(x) for x in action_space.name_sub],
        "name_line": [str(x) for x in action_space.name_line],
        "name_load": [str(x) for x in action_space.name_load],
        "name_gen": [str(x) for x in action_space.name_gen],
        "name_storage": [str(x) for x in getattr(action_space, "name_storage", [])],
        "sub_info": [int(x) for x in action_space.sub_info],
    }


def grid_signature(action_space: Any) -> str:
    """A short, stable hash of :func:`grid_layout` (sha256, 16 hex digits)."""
    payload = json.dumps(grid_layout(action_space), sort_keys=True).encode("utf-8")
    return hashlib.sha256(payload).hexdigest()[:16]
