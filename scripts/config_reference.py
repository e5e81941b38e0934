"""Write README.md's config reference from the schema (submission/config.py) and the shipped model configs.

    python scripts/config_reference.py           # rewrite the table between README.md's config-reference markers
    python scripts/config_reference.py --check   # exit 1 if README.md's table is not what the schema says

``tests/test_config_reference.py`` runs the check.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from submission.config import reference  # noqa: E402

START, END = "<!-- config-reference:start -->", "<!-- config-reference:end -->"
README = ROOT / "README.md"


def shipped() -> dict[str, dict]:
    """Model folder name -> its config.json as written, for every folder under submission/models."""
    folders = sorted((ROOT / "submission" / "models").glob("*/config.json"))
    return {path.parent.name: json.loads(path.read_text(encoding="utf-8")) for path in folders}


def expected(text: str) -> str:
    """``text`` (README.md) with the table between the markers as the schema says."""
    if text.count(START) != 1 or text.count(END) != 1 or text.index(START) > text.index(END):
        raise SystemExit(f"{README} must hold the lines {START!r} and {END!r} once each, in that order")
    before, rest = text.split(START)
    after = rest.split(END)[1]
    return f"{before}{START}\n{reference(shipped())}\n{END}{after}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="only check README.md; exit 1 when it differs")
    ns = p.parse_args(argv)
    text = README.read_text(encoding="utf-8")
    new = expected(text)
    if ns.check:
        if new != text:
            print(f"{README}: the config reference is stale; run python scripts/config_reference.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(new, encoding="utf-8")
    print(f"{README}: config reference written ({len(reference(shipped()).splitlines()) - 2} keys)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
