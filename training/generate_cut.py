"""Track 1's weeks, cut from generated weeks of the 118-bus grid it is a region of (issue 24).

The track-1 grid is 36 substations of the track-2 118-bus grid (substations 32-66 and 68, the names of its lines,
loads and units unchanged) plus 8 ``interco_<a>_<b>`` loads, one at the region's end of each line ``a_b`` that
leaves the region: the power the rest of the grid draws from it. Dispatching the region's units alone (a
chronix2grid case of the 36 substations) gives flows nothing like the bundled weeks (do-nothing lost at step 4 of a
January week, 10 lines overloaded from step 0: the region's 350 MW thermal unit ran at 264 MW where the bundled
weeks have it at 58 MW). So a track-1 week is made the way the competition's was: a week of the whole 118-bus grid
(chronix2grid on its shipped x1 case), an AC power flow of that grid at every step (LightSimBackend, no line
disconnected), and the region cut out: its loads and units as generated, each interco the flow (P and Q) entering
its boundary line at the region's end. An interco's forecast is chronix2grid's load forecast model: the next
step's value times a lognormal noise of ``planned_std``, drawn from the week's forecast seed.
``python -m training.generate --env l2rpn_neurips_2020_track1`` runs this after each 118-bus week.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from training import generate_env as folder

INTERCO = "interco_"


class CutError(RuntimeError):
    """The 118-bus week cannot be cut into a track-1 week (names do not match, the power flow fails)."""


def region_of(line_names: list[str]) -> set[int]:
    """The 118-bus substations of the region: those its lines (named ``<from>_<to>_<id>``) join."""
    return {int(s) for name in line_names for s in str(name).split("_")[:2]}


def boundary_lines(full: object, intercos: list[str], region: set[int]) -> dict[str, tuple[int, bool]]:
    """interco name -> (its line's index in the full grid, True where the line's origin is the region's end)."""
    out = {}
    for name in intercos:
        prefix = name[len(INTERCO) :] + "_"
        found = [i for i, line in enumerate(full.name_line) if str(line).startswith(prefix)]
        if len(found) != 1:
            raise CutError(f"{name}: {len(found)} lines of the 118-bus grid are named {prefix}*, expected one")
        origin = int(full.line_or_to_subid[found[0]])
        extremity = int(full.line_ex_to_subid[found[0]])
        if (origin in region) == (extremity in region):
            raise CutError(f"{name}: line {full.name_line[found[0]]} does not leave the region")
        out[name] = (found[0], origin in region)
    return out


def full_grid_flows(full_env_folder: Path, intercos: list[str], region: set[int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(P, Q) drawn from the region into each interco's line at every step of the one week in
    ``full_env_folder``: do-nothing on the 118-bus grid with no line ever disconnected."""
    from grid2op.Parameters import Parameters

    from training.scenarios import make_env

    params = Parameters()
    params.NO_OVERFLOW_DISCONNECTION = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_env(str(full_env_folder), param=params)
    try:
        lines = boundary_lines(env, intercos, region)
        index = [i for i, _ in lines.values()]
        at_origin = np.array([o for _, o in lines.values()])
        obs, rows_p, rows_q, done, step = env.reset(), [], [], False, 0
        while True:
            rows_p.append(np.where(at_origin, obs.p_or[index], obs.p_ex[index]))
            rows_q.append(np.where(at_origin, obs.q_or[index], obs.q_ex[index]))
            if done or step == env.chronics_handler.max_timestep():
                break
            obs, _, done, info = env.step(env.action_space())
            step += 1
            if done and info.get("exception"):
                raise CutError(f"the 118-bus power flow failed at step {step}: {info['exception'][0]}")
    finally:
        env.close()
    names = list(lines)
    return pd.DataFrame(rows_p, columns=names), pd.DataFrame(rows_q, columns=names)


def forecast(values: pd.DataFrame, sigma: float, rng: np.random.Generator) -> pd.DataFrame:
    """chronix2grid's load forecast model: the next step's value times a lognormal noise (the last row repeated)."""
    ahead = values.shift(-1).fillna(values.iloc[-1])
    return ahead * rng.lognormal(mean=0.0, sigma=sigma, size=values.shape[::-1]).T


def cut_week(full: Path, dest: Path, names: dict[str, list[str]], work_env: Path, sigma: float, seed: int) -> Path:
    """Write ``dest`` as a chronix2grid-like scenario folder of the region (``names``: its ``load``, ``gen`` and
    ``line`` names) from the 118-bus scenario ``full``; ``work_env`` is a copy of the 118-bus env folder to run the
    power flow in (its week has no maintenance). Returns ``dest``."""
    loads, gens = names["load"], names["gen"]
    week = work_env / "chronics" / "week"
    shutil.rmtree(week, ignore_errors=True)
    week.mkdir(parents=True)
    for name in folder.WEEK_FILES:
        shutil.copyfile(full / name, week / name)
    rows = len(pd.read_csv(full / "load_p.csv.bz2", sep=";", usecols=[0]))
    intercos = [n for n in loads if n.startswith(INTERCO)]
    p, q = full_grid_flows(work_env, intercos, region_of(names["line"]))
    if len(p) != rows:
        raise CutError(f"the power flow gave {len(p)} steps for {rows} rows")
    rng = np.random.default_rng([seed, 1])  # not the stream the units' forecast draws from the same seed
    dest.mkdir(parents=True, exist_ok=True)
    for kind, flows in (("p", p), ("q", q)):
        for suffix, interco in (("", flows), ("_forecasted", forecast(flows, sigma, rng))):
            grid = pd.read_csv(full / f"load_{kind}{suffix}.csv.bz2", sep=";")
            table = pd.concat([grid, interco.round(1)], axis=1)[loads]
            table.to_csv(dest / f"load_{kind}{suffix}.csv.bz2", sep=";", index=False, float_format="%.1f")
    for name in ("prod_p", "prod_p_forecasted", "prod_v"):
        table = pd.read_csv(full / f"{name}.csv.bz2", sep=";")[gens]
        table.to_csv(dest / f"{name}.csv.bz2", sep=";", index=False, float_format="%.1f")
    for name in ("start_datetime.info", "time_interval.info"):
        shutil.copyfile(full / name, dest / name)
    return dest
