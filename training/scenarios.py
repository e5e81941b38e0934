"""Making environments for training, table building and validation; the project's seed policy.

Seeds: >= 10000 for training and validation (validation starts at ``VALIDATION_SEED_START``);
0-99 for evaluation in tests, benchmarks and the docs; 100-9999 are reserved for evaluation outside the
project and are refused here.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

TRAIN_SEED_START = 10000
VALIDATION_SEED_START = 50000
RESERVED = range(100, 10000)  # evaluation outside the project: refused everywhere here

BUNDLED = ("l2rpn_case14_sandbox", "l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track2")


def check_training_seed(seed: int) -> int:
    """Training and table building only use seeds >= 10000."""
    seed = int(seed)
    if seed < TRAIN_SEED_START:
        raise ValueError(
            f"seed {seed} is not a training seed: training and validation use seeds >= {TRAIN_SEED_START} "
            "(0-99 are evaluation seeds, 100-9999 are reserved for evaluation outside the project)"
        )
    return seed


class DatasetError(ValueError):
    """A dataset name or path that is neither a folder, nor a bundled test env, nor a downloaded dataset."""


def make_env(name: str, test: bool | None = None, **kwargs: Any) -> Any:
    """``grid2op.make`` with LightSimBackend on a dataset given by name or path (see :func:`resolve_dataset`);
    ``test`` forces grid2op's offline test version on (True) or off (False) instead."""
    import grid2op
    from lightsim2grid import LightSimBackend

    source, offline = resolve_dataset(name) if test is None else (str(name), test)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid2op.make(source, test=offline, backend=LightSimBackend(), **kwargs)


def resolve_dataset(name: str) -> tuple[str, bool]:
    """``(what grid2op.make gets, test)`` for a dataset: a folder path; a test env bundled with grid2op (the
    offline ``test=True`` version of a competition env, e.g. ``l2rpn_neurips_2020_track1``); else a full dataset
    already downloaded to grid2op's data folder (e.g. ``l2rpn_neurips_2020_track1_small``). Nothing is ever
    downloaded: anything else is an error that says where to put the dataset."""
    import grid2op

    path = Path(name).expanduser()
    if path.is_dir():
        return str(path.resolve()), False
    if path.exists() or os.sep in str(name):
        raise DatasetError(f"dataset {name!r}: no such folder")
    bundled = grid2op.list_available_test_env()
    if name in bundled:
        return str(name), True
    if (Path(grid2op.get_current_local_dir()) / name).is_dir():
        return str(name), False
    raise DatasetError(
        f"unknown dataset {name!r}: not a folder, not downloaded to {grid2op.get_current_local_dir()}, and not a test "
        f"env bundled with grid2op ({', '.join(sorted(bundled))}). Download it once with grid2op "
        "(grid2op.make(name) on a machine with internet) or pass its folder"
    )


def dataset_name(name: str) -> str:
    """A short name for a dataset given by name or path (for default run folders)."""
    return Path(str(name)).expanduser().name or str(name)


def mixes(env: Any) -> dict[str | None, Any]:
    """Mix name -> environment for a multimix environment (track 2); ``{None: env}`` for a plain one."""
    if hasattr(env, "keys") and callable(env.keys):
        return {str(m): env[m] for m in env.keys()}
    return {None: env}
