"""Set inference keys of a model folder's config.json (K, thresholds, switches) and record it in MANIFEST.json.

    python -m training.configure --model-dir submission/models/l2rpn_neurips_2020_track1 \\
        --set widen_rho=1.0 --why "evaluate.py seeds 50000-50009: ..."

Values are parsed as JSON (``true``, ``0.95``, ``null``, ``100``, ``'"table-order"'``); only keys of the submission's
config schema (``submission/config.py``) are accepted, and the result is validated before it is written.
``--unset KEY`` removes a key (the default applies).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from submission.config import SCHEMA, ModelError, validate_config
from training.manifest import command_line, update_manifest

KEYS = set(SCHEMA)


def parse_setting(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or key not in KEYS:
        raise ValueError(f"--set takes KEY=VALUE with KEY one of {sorted(KEYS)}; got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError as exc:
        raise ValueError(f"value of {key} is not JSON: {value!r}") from exc


def earlier_runs(model_dir: Path) -> list[dict]:
    """The configure runs already recorded in MANIFEST.json, oldest first (each run keeps the ones before it)."""
    path = model_dir / "MANIFEST.json"
    last = json.loads(path.read_text()).get("configure") if path.is_file() else None
    if not last:
        return []
    return [*last.get("earlier", []), {k: v for k, v in last.items() if k != "earlier"}]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model-dir", type=Path, required=True, help="model folder holding config.json")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a config key to set (repeatable)")
    p.add_argument("--unset", action="append", default=[], metavar="KEY", help="a config key to remove (repeatable)")
    p.add_argument("--why", default="", help="the measurement behind the change, kept in MANIFEST.json")
    ns = p.parse_args(argv)
    path = ns.model_dir / "config.json"
    try:
        settings = dict(parse_setting(s) for s in ns.set)
        config = json.loads(path.read_text())
        config.update(settings)
        for key in ns.unset:
            if key not in config:
                raise ValueError(f"--unset {key}: {path} has no such key")
            del config[key]
        validate_config(config, path)
    except (ValueError, OSError, ModelError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path.write_text(json.dumps(config, indent=2) + "\n")
    entry = {"command": command_line(), "set": settings, "unset": ns.unset, "why": ns.why}
    update_manifest(ns.model_dir, "configure", entry | {"earlier": earlier_runs(ns.model_dir)}, ["config.json"])
    print(f"{path}: {settings}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
