"""The grids chronix2grid makes weeks for, and the generator inputs ("case" folders) each one needs (issue 24).

chronix2grid ships the inputs of one grid, the track-2 118-bus grid with the x1 mix (``case118_l2rpn_neurips_1x``).
The two others are built from what the bundled env folders hold, as the competition's data was:

- **track 2 x2.5**: the x1 case with every wind and solar generator's capacity scaled by its ratio of Pmax in the
  two bundled mixes' ``prods_charac.csv`` (x2.5 over x1; thermal, hydro and nuclear units are the same in both).
- **track 1** (36 substations, a region of the 118-bus grid): the env's own ``grid.json`` and ``prods_charac.csv``;
  ``loads_charac.csv`` built here. Its loads keep the 118-bus grid's names, so each is located and typed as that
  grid's load of the same name; its 8 ``interco_*`` loads (the flows to the rest of the 118-bus grid) are located
  at the 118-bus substation their name gives (:func:`interco_location`). Every load's scale (chronix2grid's
  ``Pmax``) is read from the bundled track-1 chronics: chronix2grid draws ``load = Pmax x weekly pattern (mean 1)
  x (seasonal factor + noise)``, so ``Pmax = mean load / mean seasonal factor`` over each bundled week, averaged
  over the weeks. An interco's mean is negative where the region imports: its Pmax is negative and its flow
  follows the demand pattern, not the outer grid's state (a limitation said in docs/scenarios.md).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

X1_CASE = "case118_l2rpn_neurips_1x"
RENEWABLE = ("wind", "solar")
# chronix2grid's seasonal factor of the load (consumption_utils.get_seasonal_pattern): 1 on 15 February, 4/7 in August
SEASON_MEAN, SEASON_AMPLITUDE, SEASON_PHASE_DAYS = 5.5 / 7.0, 1.5 / 7.0, 45.0


@dataclass(frozen=True)
class Grid:
    """One grid that weeks are made for: its name on the command line, the bundled env and mix it copies, and the
    chronix2grid case folder name its inputs get."""

    name: str
    dataset: str
    mix: str | None
    case: str


GRIDS = {
    g.name: g
    for g in (
        Grid("l2rpn_neurips_2020_track2/x1", "l2rpn_neurips_2020_track2", "x1", X1_CASE),
        Grid("l2rpn_neurips_2020_track2/x2.5", "l2rpn_neurips_2020_track2", "x2.5", "case118_l2rpn_neurips_2_5x"),
        Grid("l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track1", None, "case36_l2rpn_neurips_track1"),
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
    elif grid.mix is None:
        build_track1_case(case, bundled_folder(grid.dataset), generation / X1_CASE)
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


def seasonal_factor(times: pd.DatetimeIndex) -> pd.Series:
    """chronix2grid's seasonal factor of the load at ``times``."""
    start_year = pd.to_datetime([f"{t.year}-01-01" for t in times])
    days = (times - start_year).total_seconds() / 86400.0
    angle = 2.0 * math.pi * (days - SEASON_PHASE_DAYS) / 365.0
    return pd.Series(SEASON_MEAN + SEASON_AMPLITUDE * pd.Series(angle).map(math.cos).to_numpy(), index=times)


def load_scale(chronics: Path) -> pd.Series:
    """Each load's chronix2grid Pmax as read from the bundled weeks under ``chronics`` (mean over weeks of mean load
    over mean seasonal factor)."""
    estimates = []
    for week in sorted(p for p in chronics.iterdir() if (p / "load_p.csv.bz2").is_file()):
        load = pd.read_csv(week / "load_p.csv.bz2", sep=";")
        start = pd.to_datetime((week / "start_datetime.info").read_text().strip())
        step = pd.to_timedelta((week / "time_interval.info").read_text().strip() + ":00")
        times = pd.DatetimeIndex([start + i * step for i in range(len(load))])
        estimates.append(load.mean() / seasonal_factor(times).mean())
    if not estimates:
        raise ValueError(f"{chronics}: no bundled week to read the loads' scale from")
    return pd.concat(estimates, axis=1).mean(axis=1)


def build_track1_case(case: Path, env_folder: Path, x1_case: Path) -> None:
    """Turn ``case`` (a copy of the x1 case) into the track-1 grid's: its grid, its units, its loads."""
    for name in ("grid.json", "prods_charac.csv"):
        shutil.copyfile(env_folder / name, case / name)
    scale = load_scale(env_folder / "chronics")
    x1_loads = pd.read_csv(x1_case / "loads_charac.csv").set_index("name")
    x1_prods = pd.read_csv(x1_case / "prods_charac.csv")
    region = x1_loads.loc[[n for n in scale.index if n in x1_loads.index]]
    rows = []
    for name, pmax in scale.items():
        if name in x1_loads.index:
            row = x1_loads.loc[name].to_dict()
        else:  # interco_<118-bus substation>_<id>: where the region meets the rest of the grid
            row = {"bus": int(str(name).split("_")[1]), "zone": "R2", "PF": 0.0, "vn_kv": 138.0}
            row |= interco_location(row["bus"], x1_loads, x1_prods, region)
        rows.append({**row, "name": name, "Pmax": round(float(pmax), 1), "type": "residential"})
    columns = ["name", *[c for c in x1_loads.reset_index().columns if c != "name"]]
    pd.DataFrame(rows)[columns].to_csv(case / "loads_charac.csv", index=False)


def interco_location(sub: int, loads: pd.DataFrame, prods: pd.DataFrame, region: pd.DataFrame) -> dict:
    """Generator coordinates for an interco at 118-bus substation ``sub``: a load's or unit's there, else the
    centroid of the region's loads (the coordinates only shape the spatial correlation of the load noise)."""
    at = loads[loads["bus"] == sub]
    at = at if len(at) else prods[prods["bus"] == sub]
    at = at if len(at) else region
    return {"x": int(round(at["x"].mean())), "y": int(round(at["y"].mean()))}
