"""What the user names on the command line: seeds, environments (and their mixes), and a private env copy.

Nothing here imports grid2op at module level, so ``--help`` and seed errors stay instant.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

from training import scenarios  # env making and the project's one seed policy (no torch involved)
from training.scenarios import RESERVED, TRAIN_SEED_START

DEFAULT_ENV = "l2rpn_neurips_2020_track1"
DEFAULT_SEEDS = list(range(10))


class UserError(Exception):
    """Bad input from the user: reported as one line, without a traceback."""


# ---- seeds -----------------------------------------------------------------------------------------------------
def parse_seeds(tokens: list[str]) -> list[int]:
    """``["0", "3-5", "7,8"]`` -> ``[0, 3, 4, 5, 7, 8]``; refuses reserved and negative seeds."""
    seeds: list[int] = []
    for token in (t for raw in tokens for t in raw.split(",") if t):
        try:
            low, _, high = token.partition("-")
            first, last = int(low), int(high or low)
        except ValueError:
            raise UserError(f"bad seed {token!r}: use integers (3) or inclusive ranges (0-9)") from None
        if last < first:
            raise UserError(f"bad seed range {token!r}: the end is before the start")
        seeds.extend(range(first, last + 1))
    if not seeds:
        raise UserError("no seeds given")
    check_seeds(seeds)
    return seeds


def check_seeds(seeds: list[int]) -> None:
    """Refuse negative and reserved seeds; warn on training/validation seeds."""
    if any(s < 0 for s in seeds):
        raise UserError("seeds must be >= 0")
    reserved = [s for s in seeds if s in RESERVED]
    if reserved:
        raise UserError(
            f"seeds {RESERVED.start}-{RESERVED.stop - 1} are reserved for the final evaluation "
            f"(got {reserved[:5]}{'...' if len(reserved) > 5 else ''}); use 0-99 for local evaluation"
        )
    if any(s >= TRAIN_SEED_START for s in seeds):
        print(
            f"warning: seeds >= {TRAIN_SEED_START} are training/validation seeds; scores on them are optimistic",
            file=sys.stderr,
        )


# ---- environments ----------------------------------------------------------------------------------------------
def make_env(dataset: str | Path, test: bool = False) -> Any:
    """``grid2op.make`` with the LightSim backend (always: the submission is tuned and timed on it)."""
    return scenarios.make_env(str(dataset), test=test)


def env_sources(name: str, mix: str | None) -> list[tuple[str | None, Path]]:
    """(mix name or None, folder) for each environment to score: one, or every mix of a multi-mix env."""
    from grid2op.Environment import MultiMixEnvironment

    env = open_named_env(name)
    try:
        if not isinstance(env, MultiMixEnvironment):
            if mix is not None:
                raise UserError(f"--mix given but {name} is not a multi-mix environment")
            return [(None, Path(env.get_path_env()))]
        mixes = {m: Path(e.get_path_env()) for m, e in env.items()}
    finally:
        env.close()
    if mix is None:
        return list(mixes.items())
    if mix not in mixes:
        raise UserError(f"{name} has no mix {mix!r}; its mixes are {', '.join(mixes)}")
    return [(mix, mixes[mix])]


def open_named_env(name: str) -> Any:
    """A folder path, a full dataset already downloaded, or a bundled test env (``scenarios.resolve_dataset``)."""
    try:
        source, test = scenarios.resolve_dataset(name)
    except scenarios.DatasetError as exc:
        raise UserError(str(exc)) from None
    return make_env(source, test=test)


def private_env(source: Path, workdir: Path) -> Any:
    """The env made from a fresh copy of ``source`` (no cached statistics), so scoring never writes to it."""
    copy = workdir / source.name
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("_statistics*", "__pycache__"))
    return make_env(copy)
