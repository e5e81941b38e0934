"""Small shared fixtures for the tests: bundled envs and the repo's model folders."""

from functools import cache
from pathlib import Path

from training.scenarios import make_env

ROOT = Path(__file__).resolve().parents[1]
SUBMISSION = ROOT / "submission"
MODELS = SUBMISSION / "models"


@cache
def env(name: str):
    """One bundled test env per name for the whole session (making them costs seconds)."""
    return make_env(name)
