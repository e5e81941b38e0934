"""Drawn maintenance for training episodes (issue 10, item 3): planned outages drawn anew for every env seed.

A dataset's time series each carry one fixed maintenance plan (track 1's test series: four lines out on one
august day, none in february). With ``--maintenance drawn`` the training episodes instead draw their plan the way
the competition data was generated: grid2op's ``GridStateFromFileWithForecastsWithMaintenance`` reads the loads and
productions from the files and samples, at every reset from the env seed, which of the maintainable lines go out
on each weekday between the meta's hours, with the meta's daily probability and daily cap for the month.

The meta (``maintenance_meta.json``, chronix2grid's format) is the dataset's own when its folder (or, for a
multimix, a mix's folder) has one, as the track-2 and later datasets do, or a file given by path (track 1's grid is a
part of the track-2 grid: its lines keep their names, so the track-2 meta serves once restricted to them). Lines
the meta names that the grid does not have are dropped, and said so. Validation keeps the dataset's own plans, so
that its figure stays comparable between runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from grid2op.Chronics import GridStateFromFileWithForecastsWithMaintenance

from training.scenarios import make_env, mixes

META = "maintenance_meta.json"
KEYS = (
    "maintenance_starting_hour", "maintenance_ending_hour", "line_to_maintenance",
    "daily_proba_per_month_maintenance", "max_daily_number_per_month_maintenance",
)  # fmt: skip


class MaintenanceMetaError(ValueError):
    """A maintenance meta that is missing, unreadable or does not fit the grid."""


class DrawnMaintenance(GridStateFromFileWithForecastsWithMaintenance):
    """grid2op's maintenance-drawing time series, with its meta given (``maintenance_meta``) instead of read from
    a ``maintenance_meta.json`` inside every time-series folder."""

    def __init__(self, *args: Any, maintenance_meta: dict, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.maintenance_starting_hour = int(maintenance_meta["maintenance_starting_hour"])
        self.maintenance_ending_hour = int(maintenance_meta["maintenance_ending_hour"])
        self.line_to_maintenance = set(maintenance_meta["line_to_maintenance"])
        self.daily_proba_per_month_maintenance = list(maintenance_meta["daily_proba_per_month_maintenance"])
        self.max_daily_number_per_month_maintenance = list(maintenance_meta["max_daily_number_per_month_maintenance"])
        self.maintenance_day_of_week = list(maintenance_meta.get("maintenance_day_of_week", range(5)))


def find_meta(env: Any) -> Path | None:
    """The dataset's own ``maintenance_meta.json``: in its folder, else in the first of its mixes that has one."""
    folders = [Path(env.get_path_env())] + [Path(e.get_path_env()) for e in mixes(env).values()]
    return next((f / META for f in folders if (f / META).is_file()), None)


def load_meta(env: Any, path: str | Path | None = None) -> dict:
    """The maintenance meta for ``env``'s grid: the file at ``path``, else the dataset's own (:func:`find_meta`);
    checked, with the lines the grid lacks dropped. Raises :class:`MaintenanceMetaError` naming what is wrong."""
    source = Path(path) if path is not None else find_meta(env)
    if source is None:
        raise MaintenanceMetaError(
            f"{env.get_path_env()} has no {META} to draw maintenance from: pass one with --maintenance-meta "
            "(chronix2grid's format; e.g. the track-2 dataset's x1/maintenance_meta.json serves track 1's grid)"
        )
    try:
        meta = json.loads(source.read_text())
    except (OSError, ValueError) as exc:
        raise MaintenanceMetaError(f"cannot read the maintenance meta {source}: {exc}") from exc
    missing = [k for k in KEYS if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise MaintenanceMetaError(f"{source}: missing key(s) {missing}; a maintenance meta has {list(KEYS)}")
    for key in ("daily_proba_per_month_maintenance", "max_daily_number_per_month_maintenance"):
        if not isinstance(meta[key], list) or len(meta[key]) != 12:
            raise MaintenanceMetaError(f"{source}: {key!r} must list 12 monthly values, found {meta[key]!r}")
    if any(not 0.0 <= float(p) <= 1.0 for p in meta["daily_proba_per_month_maintenance"]):
        raise MaintenanceMetaError(f"{source}: daily probabilities must lie in [0, 1]")
    grid_lines = set(str(n) for n in next(iter(mixes(env).values())).name_line)
    lines = [str(n) for n in meta["line_to_maintenance"]]
    kept = [n for n in lines if n in grid_lines]
    if not kept:
        raise MaintenanceMetaError(f"{source}: none of its lines {lines} is a line of this grid")
    if len(kept) < len(lines):
        dropped = sorted(set(lines) - set(kept))
        print(f"maintenance meta {source}: {len(dropped)} line(s) not on this grid dropped: {dropped}", file=sys.stderr)
    days = meta.get("maintenance_day_of_week", list(range(5)))  # optional in the format: Monday to Friday
    if not isinstance(days, list) or any(d not in range(7) for d in days):
        raise MaintenanceMetaError(f"{source}: 'maintenance_day_of_week' must list weekdays 0-6, found {days!r}")
    return {**{k: meta[k] for k in KEYS}, "line_to_maintenance": kept, "maintenance_day_of_week": days,
            "source": str(source)}  # fmt: skip


def make_drawn_env(name: str, meta: dict) -> Any:
    """The dataset ``name`` (``training.scenarios.make_env``) with every reset drawing its maintenance plan."""
    kwargs = {"gridvalueClass": DrawnMaintenance, "maintenance_meta": meta}
    return make_env(name, data_feeding_kwargs=kwargs)
