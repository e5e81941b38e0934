"""Datasets by name or folder (training/scenarios.py): bundled test envs, downloaded datasets, paths; never a
download."""

import shutil
from pathlib import Path

import grid2op
import pytest

from training import train as tr
from training.scenarios import DatasetError, dataset_name, make_env, resolve_dataset

CASE14 = "l2rpn_case14_sandbox"


def test_a_bundled_name_is_its_offline_test_env():
    assert resolve_dataset(CASE14) == (CASE14, True)


def test_a_downloaded_dataset_is_found_in_grid2ops_data_folder(tmp_path, monkeypatch):
    (tmp_path / "l2rpn_neurips_2020_track1_small").mkdir()
    monkeypatch.setattr(grid2op, "get_current_local_dir", lambda: str(tmp_path))
    assert resolve_dataset("l2rpn_neurips_2020_track1_small") == ("l2rpn_neurips_2020_track1_small", False)


def test_unknown_names_and_missing_folders_say_where_they_looked(tmp_path, monkeypatch):
    monkeypatch.setattr(grid2op, "get_current_local_dir", lambda: str(tmp_path))
    with pytest.raises(DatasetError, match=f"not downloaded to {tmp_path}.*{CASE14}"):
        resolve_dataset("l2rpn_icaps_2021_small")
    with pytest.raises(DatasetError, match="no such folder"):
        resolve_dataset(str(tmp_path / "nowhere" / "env"))


def test_a_folder_trains_with_the_model_of_its_grid(tmp_path):
    """A copy of the case14 test env under another name: made from its path, and train.py finds the case14
    model folder by grid signature (no --model-dir)."""
    source = Path(make_env(CASE14).get_path_env())
    folder = tmp_path / "my_case14_weeks"
    shutil.copytree(source, folder, ignore=shutil.ignore_patterns("_statistics*", "__pycache__"))
    assert resolve_dataset(str(folder)) == (str(folder.resolve()), False)
    assert dataset_name(str(folder)) == "my_case14_weeks"
    env = make_env(str(folder))
    assert len(env.chronics_handler.real_data.subpaths) == len(make_env(CASE14).chronics_handler.real_data.subpaths)
    assert tr.model_folder(env) == tr.ROOT / "submission" / "models" / CASE14
    args = tr.Args(env=str(folder), iterations=0)
    assert args.model_dir is None and Path(args.out).name == "es_my_case14_weeks"
