"""training.configure: config keys set with a MANIFEST record; unknown keys refused."""

import json
import shutil

from helpers import MODELS

from training.configure import main


def test_sets_keys_and_records_them(tmp_path):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    assert main(["--model-dir", str(model), "--set", "k=7", "--set", "widen_rho=1.0", "--why", "test"]) == 0
    config = json.loads((model / "config.json").read_text())
    assert config["k"] == 7 and config["widen_rho"] == 1.0
    stage = json.loads((model / "MANIFEST.json").read_text())["configure"]
    assert stage["set"] == {"k": 7, "widen_rho": 1.0} and stage["why"] == "test"
    assert "config.json" in stage["files"] and "action_table" in json.loads((model / "MANIFEST.json").read_text())
    assert main(["--model-dir", str(model), "--unset", "k", "--why", "second"]) == 0
    assert "k" not in json.loads((model / "config.json").read_text())
    stage = json.loads((model / "MANIFEST.json").read_text())["configure"]
    assert stage["unset"] == ["k"] and [run["why"] for run in stage["earlier"]][-1] == "test"


def test_invalid_value_is_refused_before_writing(tmp_path, capsys):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    before = (model / "config.json").read_text()
    assert main(["--model-dir", str(model), "--set", "rho_threshold=null"]) == 2
    assert "'rho_threshold' must be a number" in capsys.readouterr().err
    assert (model / "config.json").read_text() == before


def test_unknown_key_is_refused(tmp_path, capsys):
    model = tmp_path / "m"
    shutil.copytree(MODELS / "l2rpn_case14_sandbox", model)
    before = (model / "config.json").read_text()
    assert main(["--model-dir", str(model), "--set", "kk=7"]) == 2
    assert "KEY one of" in capsys.readouterr().err and (model / "config.json").read_text() == before
