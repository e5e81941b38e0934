"""The table builder's work folder (``training/action_set.py``): its files, written so that a stop loses nothing.

``states.jsonl`` (one line per critical state, appended per episode), ``episodes_done.json`` (the episodes whose
lines are complete), ``build.json`` (the command, the settings and the wall time of all calls together),
``actions.json`` and ``labels.npz`` (the ranked table and the imitation labels), and the install into a model folder.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from submission.features import DEFAULT_ATTRIBUTES
from training.manifest import command_line, update_manifest


def write_atomic(path: Path, text: str) -> None:
    """Write through a temporary file and ``os.replace``: a stop leaves the old file or the new, never half."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def episode_of(record: dict) -> tuple[int, str | None]:
    return record["episode"], record["mix"]


def finished_episodes(out: Path) -> set[tuple[int, str | None]]:
    """The (episode, mix) marked done in ``out``, with only their lines left in ``out/states.jsonl``.

    An episode's lines are appended before it is marked done, so the lines of an unmarked episode, and a last
    line cut short, are what an interrupted call left behind: they are dropped and that episode is played again.
    """
    states, done_file = out / "states.jsonl", out / "episodes_done.json"
    finished = {tuple(x) for x in json.loads(done_file.read_text())} if done_file.is_file() else set()
    if states.is_file():
        *lines, tail = states.read_text().split("\n")  # tail: "" or a line the stop cut short
        kept = [line for line in lines if episode_of(json.loads(line)) in finished]
        if len(kept) < len(lines) or tail:
            write_atomic(states, "".join(line + "\n" for line in kept))
    return finished


def write_labels(path: Path, records: list[dict], keys: list[str]) -> None:
    """features (n_states, n_features) and risks (n_states, n_table; NaN = not simulated or dropped)."""
    column = {k: i for i, k in enumerate(keys)}
    risks = np.full((len(records), len(keys)), np.nan, dtype=np.float32)
    for row, rec in enumerate(records):
        for key, value in rec["results"].items():
            if key in column:
                risks[row, column[key]] = value
    features = np.asarray([r["features"] for r in records], dtype=np.float32)
    dn = np.asarray([np.nan if r["dn_risk"] is None else r["dn_risk"] for r in records], dtype=np.float32)
    np.savez_compressed(path, features=features, risks=risks, do_nothing_risk=dn)


def install(model_dir: Path, out: Path, env: Any, env_name: str, entry: dict, thresholds: dict) -> None:
    """Copy the table into a model folder and write its config.json (table order, K = N) and MANIFEST.json."""
    from submission.signature import grid_signature

    model_dir.mkdir(parents=True, exist_ok=True)
    (model_dir / "actions.json").write_text((out / "actions.json").read_text())
    config = {
        "env_name": env_name,
        "grid_signature": grid_signature(env.action_space),
        "table": "actions.json",
        "policy": "table-order",
        "k": None,
        "features": list(DEFAULT_ATTRIBUTES),
        **thresholds,
    }
    (model_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    (model_dir / "weights.npz").unlink(missing_ok=True)  # weights belong to another table
    update_manifest(model_dir, "action_table", entry, ["actions.json", "config.json"])


def read_build(out: Path) -> dict:
    """The build record of a work folder: its command and the wall time of all its calls together."""
    path = Path(out) / "build.json"
    return json.loads(path.read_text()) if path.is_file() else {"folder": str(out), "command": "unknown"}


def settings_error(out: Path, wanted: dict, recorded: dict | None) -> str | None:
    """Why ``out`` cannot be resumed with the settings ``wanted``; None when it can or holds no states yet.

    ``recorded``: the settings its states were built with (build.json's, :func:`record_build`; None: unknown).
    """
    out = Path(out)
    if not (out / "states.jsonl").is_file() and not (out / "episodes_done.json").is_file():
        return None
    if recorded is None:
        return f"{out} holds states but no record of the settings that built them; use another --out"
    changed = [f"{k} {recorded.get(k)!r} (now {v!r})" for k, v in wanted.items() if recorded.get(k) != v]
    if not changed:
        return None
    return f"{out} was built with other settings: {', '.join(changed)}; rerun with those or use another --out"


def record_build(out: Path, wall: float, settings: dict) -> dict:
    """Add this call's wall time to ``out/build.json`` (calls that resume a folder add up) and return it.

    ``settings`` are what the folder's states are built with: :func:`settings_error` refuses a call with others once
    there are states. Record them (``wall`` 0) before the first state is written.
    """
    previous = read_build(out).get("wall_seconds", 0.0)
    build = {
        "folder": str(out),
        "command": command_line(),
        "wall_seconds": round(previous + wall, 1),
        "settings": settings,
    }
    write_atomic(Path(out) / "build.json", json.dumps(build, indent=2) + "\n")
    return build
