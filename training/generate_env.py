"""Generated weeks as a grid2op env folder: the bundled env's files, a chronics folder per week, a MANIFEST (issue 24).

The folder is what ``grid2op.make(path)`` (and so ``evaluate.py --env PATH``, ``training.scenarios.make_env``)
reads: the bundled env's ``config.py``, grid, layout and characteristics, and ``chronics/<start>_<scenario>/``
with chronix2grid's loads, productions, voltages and their forecasts, plus a maintenance plan drawn here. Weeks are
written to a hidden folder and renamed into place, so a folder under ``chronics/`` is always a complete week.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

ENV_FILES = ("config.py", "grid.json", "grid_layout.json", "prods_charac.csv", "maintenance_meta.json",
             "params.json", "params_opf.json", "difficulty_levels.json")  # fmt: skip
WEEK_FILES = ("load_p.csv.bz2", "load_p_forecasted.csv.bz2", "load_q.csv.bz2", "load_q_forecasted.csv.bz2",
              "prod_p.csv.bz2", "prod_p_forecasted.csv.bz2", "prod_v.csv.bz2", "start_datetime.info",
              "time_interval.info")  # fmt: skip
MAINTENANCE = "maintenance.csv.bz2"
FORECAST = "prod_p_forecasted.csv.bz2"
SEEDS = ("loads", "renewables", "dispatch", "maintenance", "forecast")
MANIFEST = "MANIFEST.json"


def week_name(start: dt.date, scenario: int) -> str:
    return f"{start.isoformat()}_{scenario:02d}"


def week_seeds(seed: int, start: dt.date, scenario: int, redraw: int = 0) -> dict[str, int]:
    """The seeds of one week: a pure function of (generator seed, start date, scenario), so that a week stays the
    same whatever range of weeks it is generated in; ``redraw`` > 0 draws the week again where chronix2grid's
    dispatch had no solution for the first draw."""
    entropy = [int(seed), start.toordinal(), int(scenario)] + ([int(redraw)] if redraw else [])
    state = np.random.SeedSequence(entropy).generate_state(len(SEEDS))
    return dict(zip(SEEDS, (int(v) % (2**31 - 1) for v in state), strict=True))


def init_folder(out: Path, bundled: Path) -> None:
    """Copy the bundled env's files (everything but its chronics) into ``out``."""
    (out / "chronics").mkdir(parents=True, exist_ok=True)
    for name in ENV_FILES:
        if (bundled / name).is_file() and not (out / name).is_file():
            shutil.copyfile(bundled / name, out / name)


def is_complete(week: Path) -> bool:
    return all((week / name).is_file() for name in (*WEEK_FILES, MAINTENANCE))


def draw_maintenance(lines: list[str], meta: dict | None, times: pd.DatetimeIndex, seed: int) -> pd.DataFrame:
    """A maintenance plan the way chronix2grid's meta describes it: on each maintenance weekday, every maintainable
    line goes out with the month's daily probability (at most the month's daily cap, drawn at random), from the
    starting to the ending hour. 1.0 marks a step in maintenance; ``meta`` None gives no maintenance."""
    plan = pd.DataFrame(0.0, index=range(len(times)), columns=lines)
    if meta is None:
        return plan
    rng = np.random.default_rng(seed)
    candidates = [n for n in meta["line_to_maintenance"] if n in lines]
    days = meta.get("maintenance_day_of_week", list(range(5)))
    for day in sorted(set(times.date)):
        month = day.month - 1
        draw = rng.random(len(candidates)) < float(meta["daily_proba_per_month_maintenance"][month])
        chosen = [n for n, out in zip(candidates, draw, strict=True) if out]
        cap = int(meta["max_daily_number_per_month_maintenance"][month])
        if len(chosen) > cap:
            chosen = list(rng.choice(chosen, size=cap, replace=False))
        if day.weekday() not in days or not chosen:
            continue
        hours = times.hour + times.minute / 60.0
        window = (times.date == day) & (hours >= meta["maintenance_starting_hour"])
        window &= hours < meta["maintenance_ending_hour"]
        plan.loc[window, chosen] = 1.0
    return plan


def redraw_forecast(scenario: Path, sigma: float, seed: int) -> pd.DataFrame:
    """The production forecast, chronix2grid's model (each unit's production times a lognormal noise of ``sigma``,
    ``planned_std`` in the case's params.json) drawn from a seeded generator: chronix2grid 1.2.0.post1 draws it
    from an unseeded one (``EconomicDispatch.save_results`` gets no prng), the one file that differed between two
    runs of the same seeds."""
    prod = pd.read_csv(scenario / "prod_p.csv.bz2", sep=";")
    noise = np.random.default_rng(seed).lognormal(mean=0.0, sigma=sigma, size=prod.shape[::-1]).T
    return prod * noise


def write_week(scenario: Path, dest: Path, lines: list[str], meta: dict | None, seeds: dict, sigma: float) -> None:
    """chronix2grid's scenario folder as the week ``dest`` (files copied, production forecast and maintenance drawn
    with ``seeds``), written atomically."""
    tmp = dest.parent / f".{dest.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name in WEEK_FILES:
        shutil.copyfile(scenario / name, tmp / name)
    start = pd.to_datetime((scenario / "start_datetime.info").read_text().strip())
    step = pd.to_timedelta((scenario / "time_interval.info").read_text().strip() + ":00")
    n_steps = len(pd.read_csv(scenario / "load_p.csv.bz2", sep=";", usecols=[0]))
    times = pd.DatetimeIndex([start + i * step for i in range(n_steps)])
    plan = draw_maintenance(lines, meta, times, seeds["maintenance"])
    forecast = redraw_forecast(scenario, sigma, seeds["forecast"])
    forecast.to_csv(tmp / FORECAST, sep=";", index=False, float_format="%.1f")
    # bz2 stores no timestamp: the same plan gives the same bytes
    plan.to_csv(tmp / MAINTENANCE, sep=";", index=False, float_format="%.1f")
    tmp.rename(dest)


def file_digest(folder: Path) -> str:
    """One sha256 over a week's files (names and bytes), for the MANIFEST and the reproducibility check."""
    digest = hashlib.sha256()
    for path in sorted(folder.iterdir()):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def read_manifest(out: Path) -> dict:
    path = out / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else {}


def write_manifest(out: Path, manifest: dict) -> None:
    tmp = out / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    tmp.rename(out / MANIFEST)
