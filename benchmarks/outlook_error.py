"""How far the agent's outlook of the next hours misses the injections, against persistence (issue 24).

The outlook (``submission/pipeline.py``: :func:`~submission.pipeline.day_ahead`) expects a later step's injections to
be the current ones plus how they moved over the same steps a day before. For every step with a day behind it and
the horizon ahead, in every week of an env folder's ``chronics/`` (every ``--every``-th week), this prints the summed
absolute error over the summed truth, for the loads' p and the generators' schedules, at each of the outlook's steps
ahead, next to persistence (the current injections kept). The chronics are the truth the agent never reads.

    python benchmarks/outlook_error.py data/weeks/l2rpn_neurips_2020_track2_x1_validation4 --every 5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from submission.pipeline import OUTLOOK_DAY, OUTLOOK_STEPS, day_ahead  # noqa: E402


def week_errors(folder: Path) -> dict[tuple[str, int], tuple[float, float]]:
    """(what, steps ahead) -> (persistence's relative error, the outlook's) over one week's chronics."""
    read = {name: pd.read_csv(folder / f"{name}.csv.bz2", sep=";").to_numpy(np.float64)
            for name in ("load_p", "load_q", "prod_p")}  # fmt: skip
    gen, load_p, load_q = read["prod_p"], read["load_p"], read["load_q"]
    last = max(OUTLOOK_STEPS)
    steps = np.arange(OUTLOOK_DAY, len(load_p) - last)
    if steps.size == 0:
        raise ValueError(f"{folder}: {len(load_p)} steps, fewer than a day plus {last} steps ahead")
    at = lambda t: (gen[t], load_p[t], load_q[t])  # noqa: E731
    errors = {}
    for ahead in OUTLOOK_STEPS:
        outlook = day_ahead(at(steps), at(steps - OUTLOOK_DAY), at(steps - OUTLOOK_DAY + ahead), np.inf)
        for what, index in (("generation", 0), ("load", 1)):
            truth, kept = at(steps + ahead)[index], at(steps)[index]
            scale = np.abs(truth).sum()
            errors[what, ahead] = (np.abs(truth - kept).sum() / scale, np.abs(truth - outlook[index]).sum() / scale)
    return errors


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path, help="an env folder (its chronics/ has one folder per week)")
    p.add_argument("--every", type=int, default=1, help="every n-th week, in sorted order (default: all)")
    ns = p.parse_args(argv)
    weeks = sorted(w for w in (ns.folder / "chronics").iterdir() if w.is_dir() and not w.name.startswith("."))
    weeks = weeks[:: max(ns.every, 1)]
    if not weeks:
        p.error(f"{ns.folder / 'chronics'}: no week folders")
    per_week = [week_errors(w) for w in weeks]
    print(f"{ns.folder}: {len(weeks)} weeks; summed absolute error over summed truth, mean over weeks")
    print(f"{'what':<12}{'steps ahead':>12}{'persistence':>14}{'outlook':>10}")
    for what, ahead in per_week[0]:
        kept, outlook = np.mean([e[what, ahead] for e in per_week], axis=0)
        print(f"{what:<12}{ahead:>12}{kept:>14.3f}{outlook:>10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
