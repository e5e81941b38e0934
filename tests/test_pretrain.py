"""training/pretrain.py: target and hit-rate math on hand-made arrays; on a learnable synthetic labels file,
pretraining beats table order on held-out states, is deterministic, and ships weights MLPPolicy loads."""

import json

import numpy as np
import pytest

from submission.policy import MLPPolicy, load_params
from training import pretrain as pt

N_STATES, N_ACTIONS = 320, 8
FAST = {"hidden": (32, 32, 32), "epochs": 300, "lr": 3e-3}


def synthetic_labels(path, n_states=N_STATES, n_actions=N_ACTIONS, seed=0):
    """Action j resolves the state (risk 0.8 < do-nothing 0.95) iff feature j is the largest; the others score
    worse than do-nothing (1.0..1.2) or were not simulated (NaN). A few states have do-nothing end the game."""
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n_states, n_actions + 2)).astype(np.float32)
    best = features[:, :n_actions].argmax(axis=1)
    risks = rng.uniform(1.0, 1.2, size=(n_states, n_actions)).astype(np.float32)
    risks[rng.random(risks.shape) < 0.1] = np.nan
    risks[np.arange(n_states), best] = 0.8
    dn = np.full(n_states, 0.95, np.float32)
    dn[::17] = np.nan
    np.savez_compressed(path, features=features, risks=risks, do_nothing_risk=dn)
    return path


def test_soft_targets_by_hand():
    risks = np.array([[0.5, 0.6, 0.9, np.nan], [1.1, 1.2, np.nan, np.nan], [1.5, np.nan, 2.0, 1.5]], np.float32)
    dn = np.array([0.8, 1.0, np.nan], np.float32)
    y, has = pt.soft_targets(risks, dn, temperature=0.1)
    e = np.exp(-1.0)  # the second action is 0.1 worse: weight e^-1 relative to the first
    np.testing.assert_allclose(y[0], [1 / (1 + e), e / (1 + e), 0, 0], rtol=1e-6)
    np.testing.assert_array_equal(y[1], 0)  # nothing beats do-nothing: skipped
    np.testing.assert_allclose(y[2], [1 / (2 + np.exp(-5)), 0, np.exp(-5) / (2 + np.exp(-5)), 1 / (2 + np.exp(-5))])
    assert has.tolist() == [True, False, True]
    with pytest.raises(ValueError, match="temperature"):
        pt.soft_targets(risks, dn, temperature=0)


def test_resolves_and_hit_rate_by_hand():
    risks = np.array([[1.2, 0.7, 0.9], [0.9, 1.3, np.nan]], np.float32)
    dn = np.array([0.8, np.nan], np.float32)
    resolved = pt.resolves(risks, dn)
    assert resolved.tolist() == [[False, True, False], [True, False, False]]
    table = np.tile(-np.arange(3.0), (2, 1))
    assert pt.hit_rate(table, resolved, 1) == 0.5
    assert pt.hit_rate(table, resolved, 2) == 1.0
    assert pt.hit_rate(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]), resolved, 1) == 0.0


def test_split_is_seeded_and_disjoint():
    train, val = pt.split_indices(50, 0.2, seed=3)
    assert len(val) == 10 and len(train) == 40 and not set(train) & set(val)
    np.testing.assert_array_equal(val, pt.split_indices(50, 0.2, seed=3)[1])
    assert not np.array_equal(val, pt.split_indices(50, 0.2, seed=4)[1])
    with pytest.raises(ValueError, match="val_fraction"):
        pt.split_indices(50, 1.0, seed=3)


def test_pretraining_beats_table_order_and_ships_loadable_weights(tmp_path):
    labels = synthetic_labels(tmp_path / "labels.npz")
    report = pt.pretrain(labels, tmp_path / "run" / "weights.npz", seed=10000, **FAST)
    val = report["hit_rate"]["val"]
    assert report["n_val"] == 64 and report["n_train"] == 256
    assert val["table_order"]["top1"] < 0.3  # action 0 is best in about 1/8 of the states
    assert val["policy"]["top1"] >= 0.6 and val["policy"]["top1"] > val["table_order"]["top1"] + 0.4
    assert report["losses"]["train"][-1] < report["losses"]["train"][0]
    on_disk = json.loads((tmp_path / "run" / pt.REPORT_NAME).read_text())
    assert on_disk["hit_rate"] == report["hit_rate"] and len(on_disk["losses"]["train"]) == FAST["epochs"]

    with np.load(tmp_path / "run" / "weights.npz", allow_pickle=False) as data:
        assert all(data[k].dtype == np.float32 for k in data.files)
    policy = MLPPolicy(load_params(tmp_path / "run" / "weights.npz"), attributes=[])
    assert policy.n_actions == N_ACTIONS and policy.mean.shape == (N_ACTIONS + 2,)


def test_same_seed_same_weights(tmp_path):
    labels = synthetic_labels(tmp_path / "labels.npz", n_states=60)
    small = {**FAST, "epochs": 50}
    pt.pretrain(labels, tmp_path / "a.npz", seed=7, **small)
    pt.pretrain(labels, tmp_path / "b.npz", seed=7, **small)
    pt.pretrain(labels, tmp_path / "c.npz", seed=8, **small)
    a, b, c = (load_params(tmp_path / f"{name}.npz") for name in "abc")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["W0"], c["W0"])


def test_cli_writes_weights_report_and_table(tmp_path, capsys):
    labels = synthetic_labels(tmp_path / "labels.npz", n_states=40)
    out = tmp_path / "run" / "weights.npz"
    rc = pt.main(["--labels", str(labels), "--out", str(out), "--epochs", "20", "--hidden", "8", "8", "8"])
    assert rc == 0 and out.is_file()
    printed = capsys.readouterr().out
    assert "table_order" in printed and "top10" in printed
    report = json.loads((out.parent / pt.REPORT_NAME).read_text())
    assert report["settings"]["epochs"] == 20 and report["settings"]["hidden"] == [8, 8, 8]
    assert "command" in report


def test_bad_inputs_give_clear_errors(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        pt.pretrain(tmp_path / "nope.npz", tmp_path / "w.npz")
    np.savez(tmp_path / "wrong.npz", features=np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match=r"misses arrays \['risks', 'do_nothing_risk'\]"):
        pt.pretrain(tmp_path / "wrong.npz", tmp_path / "w.npz")
    np.savez(tmp_path / "shape.npz", features=np.zeros((4, 3)), risks=np.zeros((5, 2)), do_nothing_risk=np.zeros(4))
    with pytest.raises(ValueError, match="one n"):
        pt.pretrain(tmp_path / "shape.npz", tmp_path / "w.npz")
    risks = np.full((6, 2), 1.5, np.float32)  # nothing beats do-nothing anywhere
    np.savez(tmp_path / "flat.npz", features=np.ones((6, 3)), risks=risks, do_nothing_risk=np.ones(6))
    with pytest.raises(ValueError, match="nothing to learn"):
        pt.pretrain(tmp_path / "flat.npz", tmp_path / "w.npz")
    assert pt.main(["--labels", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "w.npz")]) == 2
    assert "error:" in capsys.readouterr().err


def test_several_labels_files_are_concatenated(tmp_path):
    a, b = synthetic_labels(tmp_path / "a.npz", seed=1), synthetic_labels(tmp_path / "b.npz", n_states=40, seed=2)
    report = pt.pretrain([a, b], tmp_path / "w.npz", hidden=(8, 8, 8), epochs=5)
    assert report["n_states"] == N_STATES + 40 and report["labels"] == [str(a), str(b)]
    synthetic_labels(tmp_path / "c.npz", n_actions=N_ACTIONS + 1)
    with pytest.raises(ValueError, match="disagree"):
        pt.pretrain([a, tmp_path / "c.npz"], tmp_path / "w.npz")
