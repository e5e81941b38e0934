"""README.md's config reference is the schema's (submission/config.py), with every shipped model's values."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import config_reference  # noqa: E402

from submission.config import SCHEMA  # noqa: E402


def test_readme_config_reference_is_the_schema():
    text = config_reference.README.read_text(encoding="utf-8")
    assert config_reference.expected(text) == text, "stale: run python scripts/config_reference.py"
    table = text.split(config_reference.START)[1].split(config_reference.END)[0]
    assert all(f"| `{name}` |" in table for name in SCHEMA)
    assert all(f"`{folder}`" in table for folder in config_reference.shipped())


def test_every_key_says_what_it_accepts():
    assert all(key.check(object()) for key in SCHEMA.values())
