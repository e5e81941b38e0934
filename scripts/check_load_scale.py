"""How well training.generate_cases.load_scale recovers chronix2grid's load Pmax from bundled chronics (issue 24).

Track 1's loads_charac.csv is built with that estimate; here it is checked on the track-2 x1 grid, whose true
Pmax ships with chronix2grid: ``.venv/bin/python scripts/check_load_scale.py`` (needs the generator's venv built,
to read the package's inputs; it does not import chronix2grid).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from training.generate_cases import X1_CASE, bundled_folder, load_scale  # noqa: E402
from training.generate_venv import DEFAULT_VENV, package_input  # noqa: E402


def main() -> int:
    charac = package_input(DEFAULT_VENV) / "generation" / X1_CASE / "loads_charac.csv"
    true = pd.read_csv(charac).set_index("name")["Pmax"]
    estimate = load_scale(bundled_folder("l2rpn_neurips_2020_track2", "x1") / "chronics")
    ratio = (estimate / true.reindex(estimate.index)).replace([np.inf, -np.inf], np.nan).dropna()
    low, median, high = ratio.quantile([0.05, 0.5, 0.95])
    print(f"{len(ratio)} loads; estimated / true Pmax: median {median:.3f}, p5 {low:.3f}, p95 {high:.3f}; "
          f"total {estimate.sum():.0f} MW estimated, {true.sum():.0f} MW true")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
