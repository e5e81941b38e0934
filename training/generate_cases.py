"""The grids chronix2grid makes weeks for, and the generator inputs ("case" folders) each one needs (issue 24).

chronix2grid ships the inputs of one grid, the track-2 118-bus grid with the x1 mix (``case118_l2rpn_neurips_1x``).
The two others are built from what the bundled env folders hold, as the competition's data was:

- **track 2 x2.5**: the x1 case with every wind and solar generator's capacity scaled by its ratio of Pmax in the
  two bundled mixes' ``prods_charac.csv`` (x2.5 over x1; thermal, hydro and nuclear units are the same in both).
- **track 1** (36 substations, a region of the 118-bus grid): a week of the whole 118-bus grid from the x1 case,
  cut to the region with a power flow (training/generate_cut.py), as the competition's track-1 data was made.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

X1_CASE = "case118_l2rpn_neurips_1x"
RENEWABLE = ("wind", "solar")


@dataclass(frozen=True)
class Grid:
    """One grid that weeks are made for: its name on the command line, the bundled env and mix it copies, the
    chronix2grid case folder it is generated from, and whether its weeks are cut from that case's grid."""

    name: str
    dataset: str
    mix: str | None
    case: str
    cut: bool = False


GRIDS = {
    g.name: g
    for g in (
        Grid("l2rpn_neurips_2020_track2/x1", "l2rpn_neurips_2020_track2", "x1", X1_CASE),
        Grid("l2rpn_neurips_2020_track2/x2.5", "l2rpn_neurips_2020_track2", "x2.5", "case118_l2rpn_neurips_2_5x"),
        Grid("l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track1", None, X1_CASE, cut=True),
    )
}
ALIASES = {"l2rpn_neurips_2020_track2": "l2rpn_neurips_2020_track2/x1"}


class UnknownGridError(ValueError):
    """An --env that is none of the grids weeks can be made for."""


def grid_of(name: str) -> Grid:
    """The :class:`Grid` for a command-line name (``NAME[/MIX]``)."""
    key = ALIASES.get(name.rstrip("/"), name.rstrip("/"))
    if key not in GRIDS:
        raise UnknownGridError(f"unknown env {name!r}: weeks can be made for {', '.join(GRIDS)}")
    return GRIDS[key]


def bundled_folder(dataset: str, mix: str | None = None) -> Path:
    """The folder of a competition env bundled with grid2op (what ``grid2op.make(dataset, test=True)`` reads)."""
    import grid2op

    from training.scenarios import make_env, mixes

    if dataset not in grid2op.list_available_test_env():
        raise UnknownGridError(f"grid2op {grid2op.__version__} bundles no {dataset!r}")
    env = make_env(dataset, test=True)
    try:
        return Path(mixes(env)[mix].get_path_env())
    finally:
        env.close()


def build_inputs(grid: Grid, package_input: Path, dest: Path) -> Path:
    """A copy of chronix2grid's shipped inputs at ``dest`` with ``grid``'s case folder in it; returns ``dest``."""
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(package_input, dest, ignore=shutil.ignore_patterns("__pycache__", "*.bk"))
    generation = dest / "generation"
    if grid.case != X1_CASE:
        shutil.copytree(generation / X1_CASE, generation / grid.case)
    case = generation / grid.case
    if grid.mix == "x2.5":
        x1, x25 = bundled_folder(grid.dataset, "x1"), bundled_folder(grid.dataset, "x2.5")
        scaled = scale_renewables(
            pd.read_csv(case / "prods_charac.csv"), x1 / "prods_charac.csv", x25 / "prods_charac.csv"
        )
        scaled.to_csv(case / "prods_charac.csv", index=False)
    return dest


def scale_renewables(prods: pd.DataFrame, x1_file: Path, x25_file: Path) -> pd.DataFrame:
    """``prods`` with each wind and solar unit's Pmax times its x2.5/x1 capacity ratio in the bundled mixes."""
    x1 = pd.read_csv(x1_file).set_index("name")["Pmax"]
    x25 = pd.read_csv(x25_file).set_index("name")["Pmax"]
    out = prods.copy()
    renewable = out["type"].isin(RENEWABLE)
    ratio = (x25 / x1).reindex(out["name"]).to_numpy()
    if pd.isna(ratio[renewable.to_numpy()]).any():
        raise ValueError(f"{x25_file}: a renewable unit of the generator's case is missing from the bundled mixes")
    out.loc[renewable, "Pmax"] = (out.loc[renewable, "Pmax"].to_numpy() * ratio[renewable.to_numpy()]).round(1)
    return out
