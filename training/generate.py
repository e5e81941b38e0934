"""New weeks for training and validation with RTE's generator, chronix2grid, as grid2op env folders (issue 24).

    python -m training.generate --env l2rpn_neurips_2020_track2/x1 --start 2012-01-02 --weeks 4 --scenarios 1 \\
        --seed 10000 --out runs/generated/x1_train

writes ``--out`` as an env folder that ``grid2op.make(PATH)``, ``evaluate.py --env PATH`` and every training
command take by path: the bundled env's config, grid and layout, one ``chronics/<start>_<scenario>/`` per week
(2015 five-minute rows, forecasts included, maintenance drawn from the track-2 meta; track 1's weeks are cut from
weeks of the 118-bus grid it is a region of, training/generate_cut.py), and ``MANIFEST.json`` (the
grid, dates, seeds, versions, each week's file digest and the commands that wrote the folder). chronix2grid runs
in its own pinned environment (``training/generate_venv.py``; built on first use), never in this one. Weeks
already in the folder are kept, so an interrupted run resumes; a week is a pure function of (grid, seed, start
date, scenario), so the same command writes the same bytes. Seeds follow training/scenarios.py (>= 10000).
The grids and how their generator inputs are built: training/generate_cases.py. Results: docs/scenarios.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from training import generate_env as folder
from training.generate_cases import GRIDS, Grid, UnknownGridError, build_inputs, bundled_folder, grid_of
from training.generate_cut import CutError, cut_week
from training.generate_venv import (
    DEFAULT_VENV,
    DispatchInfeasible,
    GeneratorError,
    ensure_venv,
    find_solver,
    package_input,
    requirements_hash,
    run_week,
    versions,
)
from training.scenarios import check_training_seed

REDRAWS = 5  # draws of a week whose dispatch is infeasible, after the first
META_SOURCE = ("l2rpn_neurips_2020_track2", "x1")  # the maintenance meta every grid draws from (track 1: its lines)


class UsageError(ValueError):
    """A bad command line (the message says which flag and why)."""


def parse_date(text: str) -> dt.date:
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad date {text!r}: use YYYY-MM-DD, e.g. 2012-01-02") from None


def positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be at least 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m training.generate", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawTextHelpFormatter)  # fmt: skip
    add = parser.add_argument
    add("--env", required=True, help=f"the grid, NAME[/MIX]: {', '.join(GRIDS)} (track2 alone means x1)")
    add("--start", required=True, type=parse_date, help="start date of the first week, YYYY-MM-DD (00:00)")
    add("--weeks", type=positive, default=1, help="how many weeks, the first from --start (default 1)")
    add("--every", type=positive, default=7, help="days from one week's start to the next (default 7: consecutive\n"
        "weeks; e.g. 18 spreads 20 weeks over a year)")  # fmt: skip
    add("--scenarios", type=positive, default=1, help="independent scenarios per week (default 1)")
    add("--seed", type=int, required=True, help="generator seed, >= 10000 (each week's seeds derive from it, the\n"
        "start date and the scenario; use disjoint seeds for training and validation)")  # fmt: skip
    add("--out", type=Path, required=True, help="the env folder to write (created; weeks already there are kept)")
    add("--generator-venv", type=Path, default=DEFAULT_VENV,
        help=f"the generator's own environment, built there on first use (default {DEFAULT_VENV})")  # fmt: skip
    add("--json", action="store_true", help="print the summary as JSON on stdout instead of a table")
    return parser


def validate(args: argparse.Namespace) -> Grid:
    """The grid named by --env, after checking the flags and the existing folder agree with it."""
    args.out = args.out.expanduser().resolve()  # chronix2grid runs in another folder: absolute paths only
    try:
        grid = grid_of(args.env)
        check_training_seed(args.seed)
    except (UnknownGridError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    old = folder.read_manifest(args.out)
    if old and (old.get("grid"), old.get("generator_seed")) != (grid.name, args.seed):
        raise UsageError(f"{args.out} holds weeks of {old.get('grid')} with seed {old.get('generator_seed')}: "
                         f"a folder holds one grid and one seed; pick another --out")  # fmt: skip
    if args.out.exists() and not old and any(args.out.iterdir()):
        raise UsageError(f"{args.out} exists, is not empty and has no {folder.MANIFEST}: not a generated env folder")
    return grid


def planned(args: argparse.Namespace) -> list[tuple[dt.date, int]]:
    return [
        (args.start + dt.timedelta(days=args.every * w), k) for w in range(args.weeks) for k in range(args.scenarios)
    ]


def maintenance_meta(lines: list[str]) -> dict:
    """The track-2 maintenance meta, restricted to the lines of this grid."""
    meta = json.loads((bundled_folder(*META_SOURCE) / folder.ENV_FILES[4]).read_text())
    return {**meta, "line_to_maintenance": [n for n in meta["line_to_maintenance"] if n in lines]}


def grid_names(grid: Grid) -> dict[str, list[str]]:
    """The grid's load, unit and line names, in its order."""
    from training.scenarios import make_env, mixes

    env = make_env(grid.dataset, test=True)
    try:
        one = mixes(env)[grid.mix]
        return {key: [str(n) for n in getattr(one, f"name_{key}")] for key in ("load", "gen", "line")}
    finally:
        env.close()


@dataclass
class Ready:
    """What new weeks need, made once per run: the generator venv, its case inputs, the maintenance meta, the grid's
    names, the forecast noise, and for a cut grid (track 1) the 118-bus env folder its power flows run in."""

    venv: Path
    inputs: Path
    meta: dict
    names: dict[str, list[str]]
    sigma: float
    full_env: Path | None


def main_versions() -> dict[str, str]:
    import importlib.metadata as metadata

    return {name: metadata.version(name) for name in ("grid2op", "lightsim2grid", "numpy", "pandas")}


def prepare(args: argparse.Namespace, grid: Grid, manifest: dict) -> Ready:
    venv = ensure_venv(args.generator_venv, log=lambda m: print(m, file=sys.stderr))
    find_solver(venv)
    folder.init_folder(args.out, bundled_folder(grid.dataset, grid.mix))
    names = grid_names(grid)
    meta = maintenance_meta(names["line"])
    (args.out / folder.ENV_FILES[4]).write_text(json.dumps(meta, indent=1) + "\n")
    work = args.out / ".work"
    inputs = build_inputs(grid, package_input(venv), work / "input")
    sigma = float(json.loads((inputs / "generation" / grid.case / "params.json").read_text())["planned_std"])
    full_env = None
    if grid.cut:
        full_env = work / "full_env"
        folder.init_folder(full_env, bundled_folder(*META_SOURCE))
    manifest.setdefault("generator", versions(venv))
    manifest.setdefault("requirements_sha256", requirements_hash())
    manifest.setdefault("main_env", main_versions())  # the bundled env files and, for track 1, the power flow
    folder.write_manifest(args.out, manifest)  # from here on the folder is one of ours, even if a week fails
    return Ready(venv, inputs, meta, names, sigma, full_env)


def make_week(ready: Ready, grid: Grid, start: dt.date, seeds: dict, run: Path, dest: Path) -> None:
    """One week: chronix2grid in ``run``, cut to the region for track 1, written to ``dest``."""
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir(parents=True)
    log = run / "chronix2grid.log"
    scenario = run_week(ready.venv, ready.inputs, grid.case, start.isoformat(), seeds, run / "out", log)
    if ready.full_env is not None:
        scenario = cut_week(scenario, run / "cut", ready.names, ready.full_env, ready.sigma, seeds["forecast"])
    folder.write_week(scenario, dest, ready.names["line"], ready.meta, seeds, ready.sigma)
    shutil.rmtree(run)


def redrawn(ready: Ready, grid: Grid, seed: int, start: dt.date, k: int, run: Path, dest: Path) -> tuple[dict, int]:
    """Make the week, drawing its seeds again (up to ``REDRAWS`` times) while the dispatch has no solution; the
    seeds used and the redraw index (0: the first draw)."""
    for redraw in range(REDRAWS + 1):
        seeds = folder.week_seeds(seed, start, k, redraw)
        try:
            make_week(ready, grid, start, seeds, run, dest)
            return seeds, redraw
        except DispatchInfeasible as exc:
            if redraw < REDRAWS:
                print(f"{exc}: drawing the week again ({redraw + 1} of {REDRAWS})", file=sys.stderr)
    raise GeneratorError(f"no feasible dispatch for the week from {start} in {REDRAWS + 1} draws")


def generate(args: argparse.Namespace, grid: Grid) -> list[dict]:
    """Every planned week that the folder lacks, one chronix2grid run each; the rows of the summary."""
    manifest = folder.read_manifest(args.out) or {"grid": grid.name, "generator_seed": args.seed, "weeks": {}}
    manifest.setdefault("commands", []).append(shlex.join(["python", "-m", "training.generate", *sys.argv[1:]]))
    todo = [(d, k) for d, k in planned(args) if not folder.is_complete(args.out / "chronics" / folder.week_name(d, k))]
    rows, ready = [], None
    for start, k in tqdm(planned(args), desc=f"weeks of {grid.name}", unit="week", file=sys.stderr):
        name = folder.week_name(start, k)
        dest = args.out / "chronics" / name
        began = time.monotonic()
        if (start, k) in todo:
            ready = ready or prepare(args, grid, manifest)
            seeds, redraw = redrawn(ready, grid, args.seed, start, k, args.out / ".work" / name, dest)
            manifest["weeks"][name] = {"start": start.isoformat(), "scenario": k, "seeds": seeds, "redraw": redraw,
                                       "sha256": folder.file_digest(dest)}  # fmt: skip
            folder.write_manifest(args.out, manifest)
        status = "new" if (start, k) in todo else "kept"
        rows.append({"week": name, "status": status, "seconds": round(time.monotonic() - began, 1)})
    folder.write_manifest(args.out, manifest)
    shutil.rmtree(args.out / ".work", ignore_errors=True)
    return rows


def summary(rows: list[dict], grid: Grid, out: Path) -> str:
    new = sum(r["status"] == "new" for r in rows)
    lines = [f"{'week':<16} {'status':<6} {'seconds':>8}"]
    lines += [f"{r['week']:<16} {r['status']:<6} {r['seconds']:>8.1f}" for r in rows]
    lines.append(f"{grid.name}: {new} week(s) generated, {len(rows) - new} kept, in {out}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        grid = validate(args)
        rows = generate(args, grid)
    except (UsageError, GeneratorError, CutError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        json.dumps({"grid": grid.name, "out": str(args.out), "weeks": rows})
        if args.json
        else summary(rows, grid, args.out)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
