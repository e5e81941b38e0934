"""The action table: round trip, checks on load, and grid matching by signature."""

import json
import shutil

import pytest
from helpers import MODELS, SUBMISSION, env

from submission.actions import ActionTable, ActionTableError, save_table
from submission.loader import UnsupportedGridError, find_model, make_agent
from submission.signature import grid_signature

CASE14 = "l2rpn_case14_sandbox"


def some_actions(e, n=5):
    asp = e.action_space
    return [a for s in range(e.n_sub) for a in asp.get_all_unitary_topologies_set(asp, sub_id=s)][:n]


def test_round_trip(tmp_path):
    e = env(CASE14)
    actions = some_actions(e)
    save_table(tmp_path / "t.json", [a.as_serializable_dict() for a in actions], e.action_space)
    table = ActionTable(tmp_path / "t.json", e.action_space)
    assert len(table) == len(actions)
    assert all(table[i] == a for i, a in enumerate(actions))
    doc = json.loads((tmp_path / "t.json").read_text())
    assert doc["grid_signature"] == grid_signature(e.action_space) and doc["grid2op_version"]


def test_table_from_another_grid_is_refused():
    with pytest.raises(ActionTableError, match="was built for grid"):
        ActionTable(MODELS / CASE14 / "actions.json", env("l2rpn_neurips_2020_track1").action_space)


def test_bad_action_is_named_by_index(tmp_path):
    e = env(CASE14)
    dicts = [a.as_serializable_dict() for a in some_actions(e, 3)]
    dicts[2] = {"set_bus": {"loads_id": [["no_such_load", 2]]}}
    save_table(tmp_path / "t.json", dicts, e.action_space)
    with pytest.raises(ActionTableError, match="action 2"):
        ActionTable(tmp_path / "t.json", e.action_space)


def test_non_topology_action_is_refused(tmp_path):
    e = env(CASE14)
    dicts = [{"set_line_status": [[0, -1]]}]
    save_table(tmp_path / "t.json", dicts, e.action_space)
    with pytest.raises(ActionTableError, match="action 0 is not a pure set_bus"):
        ActionTable(tmp_path / "t.json", e.action_space)


def test_not_a_table_is_refused(tmp_path):
    (tmp_path / "t.json").write_text("{}")
    with pytest.raises(ActionTableError, match="is not an action table"):
        ActionTable(tmp_path / "t.json", env(CASE14).action_space)


def test_model_is_found_by_signature_not_name():
    assert find_model(env(CASE14).action_space, SUBMISSION).name == CASE14


def test_unsupported_grid_lists_what_is_supported(tmp_path):
    shutil.copytree(MODELS / CASE14, tmp_path / "models" / "renamed_folder")
    with pytest.raises(UnsupportedGridError, match="supported grids: renamed_folder"):
        make_agent(env("l2rpn_neurips_2020_track1"), tmp_path)
    assert find_model(env(CASE14).action_space, tmp_path).name == "renamed_folder"


def test_every_shipped_model_matches_its_named_env():
    for model in sorted(MODELS.iterdir()):
        config = json.loads((model / "config.json").read_text())
        table = json.loads((model / "actions.json").read_text())
        assert config["grid_signature"] == table["grid_signature"]
        manifest = json.loads((model / "MANIFEST.json").read_text())
        assert "python -m training.action_set" in manifest["action_table"]["command"]
