"""training.configure: config keys set with a MANIFEST record; unknown keys refused."""

import json
import shutil

from helpers import MODELS

from training.configure import main


def test_sets_keys_and_records_them(tmp_path):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    assert main(["--model-dir", str(model), "--set", "k=7", "--set", "emergency_full_table=true", "--why", "test"]) == 0
    config = json.loads((model / "config.json").read_text())
    assert config["k"] == 7 and config["emergency_full_table"] is True
    stage = json.loads((model / "MANIFEST.json").read_text())["configure"]
    assert stage["set"] == {"k": 7, "emergency_full_table": True} and stage["why"] == "test"
    assert "config.json" in stage["files"] and "action_table" in json.loads((model / "MANIFEST.json").read_text())


def test_unknown_key_is_refused(tmp_path, capsys):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    before = (model / "config.json").read_text()
    assert main(["--model-dir", str(model), "--set", "kk=7"]) == 2
    assert "KEY one of" in capsys.readouterr().err and (model / "config.json").read_text() == before


def test_from_env_reads_the_opponent_and_the_overflow_rule(tmp_path):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    assert main(["--model-dir", str(model), "--from-env", "l2rpn_neurips_2020_track1"]) == 0
    config = json.loads((model / "config.json").read_text())
    assert config["overflow_allowed"] == 3 and len(config["attack_lines"]) == 10
    assert "62_63_160" in config["attack_lines"]
