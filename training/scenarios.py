"""Making environments for training, table building and validation; the project's seed policy.

Seeds: >= 10000 for training and validation (validation starts at ``VALIDATION_SEED_START``);
0-99 for evaluation in tests, benchmarks and the README; 100-9999 are reserved for evaluation outside the
project and are refused here.
"""

from __future__ import annotations

import warnings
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


def make_env(name: str, test: bool = True, **kwargs: Any) -> Any:
    """``grid2op.make`` with LightSimBackend; bundled competition envs default to their offline test version."""
    import grid2op
    from lightsim2grid import LightSimBackend

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return grid2op.make(name, test=test, backend=LightSimBackend(), **kwargs)


def mixes(env: Any) -> dict[str | None, Any]:
    """Mix name -> environment for a multimix environment (track 2); ``{None: env}`` for a plain one."""
    if hasattr(env, "keys") and callable(env.keys):
        return {str(m): env[m] for m in env.keys()}
    return {None: env}
