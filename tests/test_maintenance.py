"""Drawn maintenance for training episodes (training/maintenance.py, ``--maintenance drawn``)."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import env
from test_train import GRID, TINY, log_rows, model_copy, run_cli

from submission.features import extract
from submission.loader import load_agent, read_config
from training import train as tr
from training.es import SharedNoiseTable
from training.maintenance import MaintenanceMetaError, find_meta, load_meta, make_drawn_env
from training.model import PolicyNet
from training.scenarios import make_env
from training.workers import EpisodeSpec, RolloutWorker


def case14_meta(path: Path, lines: list[str], proba: float = 1.0) -> Path:
    """A meta for case14's series (they start on a saturday night): ``proba`` per line and day, every day of the
    week, at most one line a day."""
    meta = {
        "maintenance_starting_hour": 9, "maintenance_ending_hour": 17, "line_to_maintenance": lines,
        "daily_proba_per_month_maintenance": [proba] * 12, "max_daily_number_per_month_maintenance": [1] * 12,
        "maintenance_day_of_week": list(range(7)),
    }  # fmt: skip
    path.write_text(json.dumps(meta))
    return path


def plan(e, seed: int) -> np.ndarray:
    """The maintenance plan an episode starts with: each line's steps to its next maintenance."""
    return np.asarray(e.reset(seed=seed, options={"time serie id": 0}).time_next_maintenance).copy()


def test_the_track2_dataset_has_its_own_meta_and_track1_borrows_it_restricted_to_its_lines(capsys):
    track2 = make_env("l2rpn_neurips_2020_track2")
    own = find_meta(track2)
    assert own is not None and own.name == "maintenance_meta.json"
    assert set(load_meta(track2)["line_to_maintenance"]) <= set(next(iter(track2.values())).name_line)
    track1 = make_env("l2rpn_neurips_2020_track1")
    with pytest.raises(MaintenanceMetaError, match="--maintenance-meta"):
        load_meta(track1)
    meta = load_meta(track1, own)
    assert 0 < len(meta["line_to_maintenance"]) < len(json.loads(own.read_text())["line_to_maintenance"])
    assert set(meta["line_to_maintenance"]) <= set(track1.name_line)
    assert "dropped" in capsys.readouterr().err


@pytest.mark.parametrize(
    "change, match",
    [
        ({"line_to_maintenance": None}, "missing key"),
        ({"daily_proba_per_month_maintenance": [0.1] * 11}, "12 monthly values"),
        ({"daily_proba_per_month_maintenance": [1.5] * 12}, r"\[0, 1\]"),
        ({"line_to_maintenance": ["no_such_line"]}, "none of its lines"),
    ],
)
def test_a_bad_meta_is_refused_naming_what_is_wrong(tmp_path, change, match):
    meta = json.loads(case14_meta(tmp_path / "m.json", ["0_1_0"]).read_text())
    meta.update(change)
    meta = {k: v for k, v in meta.items() if v is not None}
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(MaintenanceMetaError, match=match):
        load_meta(env(GRID), tmp_path / "m.json")


def test_drawn_plans_replay_per_seed_and_differ_between_seeds(tmp_path):
    grid = env(GRID)
    lines = [str(n) for n in grid.name_line[:6]]
    drawn = make_drawn_env(GRID, load_meta(grid, case14_meta(tmp_path / "m.json", lines, proba=0.3)))
    plans = [plan(drawn, 10000 + s) for s in range(4)]
    assert np.array_equal(plan(drawn, 10000), plans[0])  # the same seed, the same plan, after other episodes
    assert any(not np.array_equal(plans[0], p) for p in plans[1:])
    others = np.isin(grid.name_line, lines, invert=True)
    assert np.all(np.stack(plans)[:, others] == -1)  # only the meta's lines ever go out
    assert np.any(np.stack(plans)[:, ~others] >= 0)


def test_a_worker_plays_drawn_episodes_only_when_given_a_meta(tmp_path):
    grid = env(GRID)
    meta = load_meta(grid, case14_meta(tmp_path / "m.json", [str(n) for n in grid.name_line[:6]]))
    model = model_copy(tmp_path)
    n_features = extract(grid.reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(grid.action_space, model).table), (8, 8, 8))
    spec = EpisodeSpec(0, 10000, 0, 40, drawn=True)
    plain = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1))
    with pytest.raises(ValueError, match="no maintenance meta"):
        plain.play(spec)
    worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1), maintenance_meta=meta)
    first = worker.play(spec)
    assert first == worker.play(spec)  # a pure function of the spec
    assert worker.play(spec._replace(drawn=False)) == plain.play(spec._replace(drawn=False))


def test_train_flags(tmp_path):
    with pytest.raises(ValueError, match="--maintenance must be"):
        tr.parse_args([*TINY, "--maintenance", "sometimes"])
    with pytest.raises(ValueError, match="only read with --maintenance drawn"):
        tr.parse_args([*TINY, "--maintenance-meta", str(tmp_path / "m.json")])
    assert "maintenance" in tr.RUN_FLAGS and "maintenance_meta" in tr.RUN_FLAGS


def test_a_run_with_drawn_maintenance_trains_and_records_it(tmp_path):
    grid = env(GRID)
    meta = case14_meta(tmp_path / "m.json", [str(n) for n in grid.name_line[:6]])
    model_copy(tmp_path)
    out = run_cli(tmp_path, "drawn", "--iterations", "1", "--maintenance", "drawn", "--maintenance-meta", str(meta))
    assert log_rows(out)[-1]["iteration"] == "1"
    record = json.loads((tmp_path / "model" / "MANIFEST.json").read_text())["training"]["data"]
    assert record["maintenance"] == "drawn" and record["maintenance_meta"] == str(meta)
    with pytest.raises(ValueError, match="--maintenance"):  # a resume must repeat the flags
        run_cli(tmp_path, "drawn", "--iterations", "2", "--resume")
