"""training/labels.py: the screen's labels of every table action at critical states, in labels.npz's format, agree
with obs.simulate on what they say, refuse evaluation and validation seeds, and pre-train (one file or several)."""

import json

import numpy as np
import pytest
from helpers import MODELS, env

from submission.loader import load_agent
from submission.screen import Screen
from training import labels as lb
from training import pretrain as pt

CASE14 = "l2rpn_case14_sandbox"


@pytest.fixture(scope="module")
def harvested(tmp_path_factory):
    out = tmp_path_factory.mktemp("labels") / "labels.npz"
    argv = ["--env", CASE14, "--episodes", "2", "--seed", "10000", "--critical-rho", "0.5", "--max-steps", "30"]
    assert lb.main([*argv, "--out", str(out)]) == 0
    return out


def test_labels_have_the_format_pretrain_reads(harvested):
    data = pt.load_labels(harvested)
    summary = json.loads((harvested.parent / "labels.json").read_text())
    n_table = json.loads((MODELS / CASE14 / "actions.json").read_text())["n_actions"]
    assert data["risks"].shape == (summary["n_states"], n_table) and summary["n_states"] > 10
    assert data["features"].shape[0] == summary["n_states"] and np.all(np.isfinite(data["features"]))
    assert [e["seed"] for e in summary["episodes"]] == [10000, 10001] and summary["max_steps"] == 30
    assert np.isfinite(data["risks"]).mean() > 0.5  # most table actions are modelled and end no game here


def test_a_state_label_is_what_simulate_says():
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, parameters=e.parameters)
    screen = Screen.build(e.action_space, agent.table.actions, e.parameters)
    obs = e.reset(seed=10003, options={"time serie id": 0})
    risks, dn = lb.label_state(screen, agent.table, obs, e.action_space, [])
    for i in np.flatnonzero(np.isfinite(risks))[:10]:
        sim, _, done, info = obs.simulate(agent.table[i])
        assert not done and abs(float(sim.rho.max()) - risks[i]) < 1e-5
    sim, _, done, _ = obs.simulate(e.action_space({}))
    assert abs(float(sim.rho.max()) - dn) < 1e-5


def test_pretrain_concatenates_several_labels_files(harvested, tmp_path):
    report = pt.pretrain([harvested, harvested], tmp_path / "w.npz", hidden=(8, 8, 8), epochs=5)
    assert report["n_states"] == 2 * pt.load_labels(harvested)["risks"].shape[0]
    assert report["labels"] == [str(harvested)] * 2


@pytest.mark.parametrize("seed", ["7", "49999"])
def test_evaluation_and_validation_seeds_are_refused(seed, tmp_path, capsys):
    with pytest.raises(SystemExit):
        lb.parse_args(["--env", CASE14, "--seed", seed, "--episodes", "2", "--out", str(tmp_path / "l.npz")])
    assert "seed" in capsys.readouterr().err
