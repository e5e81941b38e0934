"""training.generate: the generated env folder grid2op makes, the CLI's errors, resume, and the pure pieces.

The fast tests use the committed generated weeks (data/generated/: one of track 2 x1, one of track 1, each made
by the command in its MANIFEST.json) and never need the generator's own environment; the one test that runs
chronix2grid is slow, and skipped where that environment has not been built.
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from training import generate, generate_cases, generate_cut, generate_env, generate_venv
from training.scenarios import make_env, mixes

ROOT = Path(__file__).resolve().parents[1]
WEEK_ENV = ROOT / "data" / "generated" / "track2_x1_week"
COMMITTED = {  # grid -> (committed env folder, bundled dataset, mix)
    "l2rpn_neurips_2020_track2/x1": (WEEK_ENV, "l2rpn_neurips_2020_track2", "x1"),
    "l2rpn_neurips_2020_track1": (ROOT / "data" / "generated" / "track1_week", "l2rpn_neurips_2020_track1", None),
}
WEEK = "2012-07-02_00"
STEPS = 7 * 288 - 2  # chronix2grid writes 2015 rows for a week; grid2op plays rows - 1 steps


@pytest.fixture(scope="module", params=list(COMMITTED))
def committed(request):
    path, dataset, mix = COMMITTED[request.param]
    env, bundled = make_env(str(path)), make_env(dataset, test=True)
    yield request.param, path, env, mixes(bundled)[mix]
    env.close()
    bundled.close()


def bundled_x1():
    env = make_env("l2rpn_neurips_2020_track2", test=True)
    return env, mixes(env)["x1"]


def test_committed_week_is_an_env_grid2op_makes(committed):
    _, _, env, bundled = committed
    for key in ("name_load", "name_gen", "name_line"):
        assert list(getattr(env, key)) == list(getattr(bundled, key))
    assert env.chronics_handler.available_chronics()[0].endswith(WEEK)
    assert env.chronics_handler.max_timestep() == STEPS
    env.seed(0)
    obs = env.reset()
    assert (obs.year, obs.month, obs.day, obs.hour_of_day) == (2012, 7, 2, 0)
    forecast, *_ = obs.simulate(env.action_space(), time_step=1)
    assert np.all(np.isfinite(forecast.load_p)) and not np.allclose(forecast.load_p, obs.load_p)
    assert 0.0 < obs.prod_p[env.gen_renewable].sum() < obs.prod_p.sum()
    # the injections balance up to the losses (a few percent), intercos included on track 1
    assert 0.0 < obs.prod_p.sum() - obs.load_p.sum() < 0.05 * obs.load_p.sum()
    assert obs.rho.max() < 1.0


def test_committed_week_files_are_the_manifests(committed):
    grid, path, _, _ = committed
    manifest = json.loads((path / generate_env.MANIFEST).read_text())
    assert manifest["grid"] == grid and manifest["generator"]["chronix2grid"] == "1.2.0.post1"
    assert set(manifest["weeks"]) == {WEEK}
    assert generate_env.file_digest(path / "chronics" / WEEK) == manifest["weeks"][WEEK]["sha256"]
    assert manifest["weeks"][WEEK]["seeds"] == generate_env.week_seeds(10000, dt.date(2012, 7, 2), 0)


def test_committed_week_maintenance_is_drawn_within_the_meta(committed):
    _, path, env, _ = committed
    plan = pd.read_csv(path / "chronics" / WEEK / generate_env.MAINTENANCE, sep=";")
    meta = json.loads((path / "maintenance_meta.json").read_text())
    assert list(plan.columns) == list(env.name_line)
    out = plan.columns[plan.sum() > 0]
    assert set(out) <= set(meta["line_to_maintenance"])
    times = pd.date_range("2012-07-02", periods=len(plan), freq="5min")
    busy = plan.sum(axis=1) > 0
    assert ((times.hour[busy] >= 9) & (times.hour[busy] < 17)).all() and (times.weekday[busy] < 5).all()


def run_cli(*args: str) -> int:
    return generate.main(list(args))


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--env", "l2rpn_case14_sandbox", "--start", "2012-01-02", "--seed", "10000"], "unknown env"),
        (["--env", "l2rpn_neurips_2020_track1", "--start", "2012-01-02", "--seed", "500"], "not a training seed"),
    ],
)
def test_cli_refuses_bad_env_and_seed(tmp_path, capsys, flags, message):
    assert run_cli(*flags, "--out", str(tmp_path / "out")) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_bad_date(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        run_cli(
            "--env", "l2rpn_neurips_2020_track1", "--start", "2012-02-30", "--seed", "10000", "--out", str(tmp_path)
        )
    assert exit_.value.code == 2 and "bad date '2012-02-30'" in capsys.readouterr().err


def test_cli_refuses_a_folder_of_another_grid_or_seed(tmp_path, capsys):
    shutil.copytree(WEEK_ENV, tmp_path / "env")
    for env, seed in (("l2rpn_neurips_2020_track1", "10000"), ("l2rpn_neurips_2020_track2/x1", "10001")):
        assert run_cli("--env", env, "--start", "2012-07-02", "--seed", seed, "--out", str(tmp_path / "env")) == 2
        assert "a folder holds one grid and one seed" in capsys.readouterr().err


def test_missing_solver_says_how_to_install_one(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(generate_venv.GeneratorError, match="pip install cbcbox"):
        generate_venv.find_solver(tmp_path / "venv")


def test_resume_keeps_weeks_and_needs_no_generator(tmp_path, capsys):
    shutil.copytree(WEEK_ENV, tmp_path / "env")
    before = generate_env.file_digest(tmp_path / "env" / "chronics" / WEEK)
    nowhere = tmp_path / "no-venv"
    flags = ["--env", "l2rpn_neurips_2020_track2", "--start", "2012-07-02", "--seed", "10000", "--json"]
    assert run_cli(*flags, "--out", str(tmp_path / "env"), "--generator-venv", str(nowhere)) == 0
    report = json.loads(capsys.readouterr().out)
    assert [(w["week"], w["status"]) for w in report["weeks"]] == [(WEEK, "kept")]
    assert not nowhere.exists()
    assert generate_env.file_digest(tmp_path / "env" / "chronics" / WEEK) == before
    assert len(json.loads((tmp_path / "env" / generate_env.MANIFEST).read_text())["commands"]) == 2


def test_week_seeds_are_a_pure_function_of_seed_date_and_scenario():
    monday = dt.date(2012, 3, 5)
    seeds = generate_env.week_seeds(10000, monday, 0)
    assert seeds == generate_env.week_seeds(10000, monday, 0)
    others = [generate_env.week_seeds(10001, monday, 0), generate_env.week_seeds(10000, monday, 1)]
    others.append(generate_env.week_seeds(10000, monday + dt.timedelta(days=7), 0))
    assert all(o != seeds for o in others) and set(seeds) == set(generate_env.SEEDS)


def test_draw_maintenance_follows_probability_cap_hours_and_weekdays():
    times = pd.date_range("2012-07-06", periods=3 * 288, freq="5min")  # Friday, Saturday, Sunday
    meta = {"line_to_maintenance": ["a", "b"], "maintenance_starting_hour": 9, "maintenance_ending_hour": 17}
    meta |= {"daily_proba_per_month_maintenance": [1.0] * 12, "max_daily_number_per_month_maintenance": [1] * 12}
    plan = generate_env.draw_maintenance(["a", "b", "c"], meta, times, seed=3)
    assert plan["c"].sum() == 0 and plan[["a", "b"]].sum(axis=1).max() == 1  # the cap: one line a day
    assert plan[["a", "b"]].to_numpy().sum() == 8 * 12  # Friday 9:00-17:00 only: 96 steps
    assert (times[plan.sum(axis=1) > 0].hour.unique() == list(range(9, 17))).all()
    assert plan.equals(generate_env.draw_maintenance(["a", "b", "c"], meta, times, seed=3))
    none = {**meta, "daily_proba_per_month_maintenance": [0.0] * 12}
    assert generate_env.draw_maintenance(["a", "b"], none, times, seed=3).to_numpy().sum() == 0


def test_scale_renewables_uses_each_units_ratio(tmp_path):
    pd.DataFrame({"name": ["w", "s", "t"], "Pmax": [10.0, 20.0, 100.0]}).to_csv(tmp_path / "x1.csv", index=False)
    pd.DataFrame({"name": ["w", "s", "t"], "Pmax": [25.0, 50.0, 100.0]}).to_csv(tmp_path / "x25.csv", index=False)
    case = pd.DataFrame({"name": ["w", "s", "t"], "Pmax": [12.0, 20.0, 90.0], "type": ["wind", "solar", "thermal"]})
    scaled = generate_cases.scale_renewables(case, tmp_path / "x1.csv", tmp_path / "x25.csv")
    assert scaled["Pmax"].tolist() == [30.0, 50.0, 90.0]


def test_track1_region_and_its_boundary_lines_in_the_118_bus_grid():
    track1 = make_env("l2rpn_neurips_2020_track1", test=True)
    multi, x1 = bundled_x1()
    try:
        region = generate_cut.region_of(list(track1.name_line))
        intercos = [str(n) for n in track1.name_load if str(n).startswith(generate_cut.INTERCO)]
        lines = generate_cut.boundary_lines(x1, intercos, region)
    finally:
        multi.close()
        track1.close()
    assert region == set(range(32, 67)) | {68} and len(intercos) == 8
    for name, (line, at_origin) in lines.items():
        assert str(x1.name_line[line]).startswith(name[len(generate_cut.INTERCO) :] + "_")
        inside = x1.line_or_to_subid[line] if at_origin else x1.line_ex_to_subid[line]
        outside = x1.line_ex_to_subid[line] if at_origin else x1.line_or_to_subid[line]
        assert inside in region and outside not in region


def test_interco_forecast_is_the_next_step_with_noise():
    values = pd.DataFrame({"a": [1.0, 2.0, 4.0], "b": [-3.0, -5.0, -6.0]})
    exact = generate_cut.forecast(values, 0.0, np.random.default_rng(0))
    assert exact.to_numpy().tolist() == [[2.0, -5.0], [4.0, -6.0], [4.0, -6.0]]
    noisy = generate_cut.forecast(values, 0.01, np.random.default_rng(0))
    assert np.allclose(noisy, exact, rtol=0.05) and not np.allclose(noisy, exact)


VENV = generate_venv.DEFAULT_VENV


@pytest.mark.slow
@pytest.mark.skipif(not generate_venv.is_ready(VENV), reason=f"the generator's environment is not built in {VENV}")
@pytest.mark.parametrize("grid", list(COMMITTED))
def test_same_command_writes_the_same_bytes(tmp_path, grid):
    """Generated twice, the committed week of each grid is bit-identical to the committed one (1-2 min each)."""
    for run in ("a", "b"):
        assert run_cli("--env", grid, "--start", "2012-07-02", "--seed", "10000", "--out", str(tmp_path / run)) == 0
    digests = {generate_env.file_digest(tmp_path / run / "chronics" / WEEK) for run in ("a", "b")}
    assert digests == {generate_env.file_digest(COMMITTED[grid][0] / "chronics" / WEEK)}


def test_an_infeasible_dispatch_draws_the_week_again(monkeypatch, tmp_path):
    calls = []

    def make_week(ready, grid, start, seeds, run, dest):
        calls.append(seeds)
        if len(calls) < 3:
            raise generate_venv.DispatchInfeasible("no solution")

    monkeypatch.setattr(generate, "make_week", make_week)
    monday = dt.date(2012, 5, 7)
    seeds, redraw = generate.redrawn(None, None, 20000, monday, 0, tmp_path / "run", tmp_path / "week")
    assert redraw == 2 and seeds == generate_env.week_seeds(20000, monday, 0, 2) == calls[-1]
    assert calls[0] == generate_env.week_seeds(20000, monday, 0) and len({json.dumps(c) for c in calls}) == 3


def test_a_week_infeasible_in_every_draw_is_an_error_naming_it(monkeypatch, tmp_path, capsys):
    def make_week(ready, grid, start, seeds, run, dest):
        raise generate_venv.DispatchInfeasible("no solution")

    monkeypatch.setattr(generate, "make_week", make_week)
    with pytest.raises(generate_venv.GeneratorError, match=f"2012-06-30 in {generate.REDRAWS + 1} draws"):
        generate.redrawn(None, None, 29000, dt.date(2012, 6, 30), 0, tmp_path / "run", tmp_path / "week")
    told = capsys.readouterr().err.splitlines()  # one line per draw again, the last of them REDRAWS of REDRAWS
    assert len(told) == generate.REDRAWS and told[-1].endswith(f"({generate.REDRAWS} of {generate.REDRAWS})")


def test_planned_weeks_follow_start_every_and_scenarios(tmp_path):
    args = generate.build_parser().parse_args(
        ["--env", "l2rpn_neurips_2020_track1", "--start", "2012-01-05", "--weeks", "3", "--every", "18",
         "--scenarios", "2", "--seed", "20000", "--out", str(tmp_path)]
    )  # fmt: skip
    starts = [dt.date(2012, 1, 5), dt.date(2012, 1, 23), dt.date(2012, 2, 10)]
    assert generate.planned(args) == [(d, k) for d in starts for k in (0, 1)]
