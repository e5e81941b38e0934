"""MANIFEST.json: which command, commit and data produced the files of a model folder."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def git_commit() -> str:
    """HEAD's hash, with ``+dirty`` when tracked code has uncommitted changes (model folders, the outputs, aside)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        code_only = ["--", ".", ":(exclude)submission/models"]
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "-uno", *code_only], cwd=ROOT, capture_output=True, text=True
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def command_line() -> str:
    """The command as it was typed: ``python -m package.module args`` for a module run from the repo."""
    script = Path(sys.argv[0]).resolve()
    try:
        module = ".".join(script.relative_to(ROOT).with_suffix("").parts)
        head = ["python", "-m", module]
    except ValueError:
        head = ["python", str(script)]
    return " ".join(shlex.quote(a) for a in [*head, *sys.argv[1:]])


def update_manifest(model_dir: Path, stage: str, entry: dict[str, Any], files: list[str]) -> None:
    """Record ``stage`` (e.g. "action_table", "training") in ``model_dir/MANIFEST.json``, keeping other stages."""
    path = Path(model_dir) / "MANIFEST.json"
    manifest = json.loads(path.read_text()) if path.is_file() else {}
    manifest[stage] = {
        **entry,
        "commit": git_commit(),
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "files": {name: sha256(Path(model_dir) / name) for name in files},
    }
    path.write_text(json.dumps(manifest, indent=2) + "\n")
