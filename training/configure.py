"""Set inference keys of a model folder's config.json (K, thresholds, switches) and record it in MANIFEST.json.

    python -m training.configure --model-dir submission/models/l2rpn_neurips_2020_track1 \\
        --set emergency_full_table=true --why "evaluate.py seeds 0-9: ..."

Values are parsed as JSON (``true``, ``0.95``, ``null``, ``100``, ``'"table-order"'``); only keys the agent reads
are accepted. ``--from-env NAME`` sets the keys that are facts of the environment rather than choices: the lines
its opponent attacks (``attack_lines``) and how long a line may stay overloaded (``overflow_allowed``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from submission.agent import DEFAULTS
from training.manifest import command_line, update_manifest

KEYS = {*DEFAULTS, "policy"}  # what the agent reads at load time (the policy mode included)


def parse_setting(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or key not in KEYS:
        raise ValueError(f"--set takes KEY=VALUE with KEY one of {sorted(KEYS)}; got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError as exc:
        raise ValueError(f"value of {key} is not JSON: {value!r}") from exc


def env_settings(name: str) -> dict:
    """``attack_lines`` and ``overflow_allowed`` read from the environment ``name`` (each mix of a multimix)."""
    from training.scenarios import make_env, mixes

    settings: dict = {}
    for mix in mixes(make_env(name)).values():
        lines = list(mix.get_kwargs().get("kwargs_opponent", {}).get("lines_attacked", []) or [])
        allowed = int(mix.parameters.NB_TIMESTEP_OVERFLOW_ALLOWED)
        found = {"attack_lines": [str(n) for n in lines], "overflow_allowed": allowed}
        if settings and found != settings:
            raise ValueError(f"the mixes of {name} differ in {sorted(k for k in found if found[k] != settings[k])}")
        settings = found
    return settings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model-dir", type=Path, required=True, help="model folder holding config.json")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a config key to set (repeatable)")
    p.add_argument("--from-env", metavar="NAME", help="also set attack_lines and overflow_allowed from this env")
    p.add_argument("--why", default="", help="the measurement behind the change, kept in MANIFEST.json")
    ns = p.parse_args(argv)
    path = ns.model_dir / "config.json"
    try:
        settings = env_settings(ns.from_env) if ns.from_env else {}
        settings.update(parse_setting(s) for s in ns.set)
        config = json.loads(path.read_text())
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config.update(settings)
    path.write_text(json.dumps(config, indent=2) + "\n")
    update_manifest(
        ns.model_dir, "configure", {"command": command_line(), "set": settings, "why": ns.why}, ["config.json"]
    )
    print(f"{path}: {settings}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
