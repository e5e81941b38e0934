"""End-to-end tests of the ES learner (training/train.py) and its rollout workers on l2rpn_case14_sandbox.

Tiny settings throughout (2 pairs, 30-step episodes, 8-wide layers). The copied model folder lowers the
agent's ``rho_threshold`` so it searches on most steps: the policy then changes the returns and θ really moves.
"""

import csv
import json
import shutil

import numpy as np
import pytest
from helpers import MODELS, env

from submission.features import extract
from submission.loader import load_agent, read_config
from submission.policy import load_params
from training import train as tr
from training.artifacts import LOG_FIELDS
from training.model import PolicyNet, params_to_flat
from training.workers import EpisodeSpec, RolloutWorker, chunks, loss_fraction

GRID = "l2rpn_case14_sandbox"
TINY = ["--env", GRID, "--pairs", "2", "--episode-steps", "30", "--hidden", "8", "8", "8", "--train-k", "3"]
TINY += ["--noise-size", "100000", "--validate-every", "1", "--validation-episodes", "2", "--norm-steps", "60"]


def model_copy(root):
    """The repo's case14 model folder, copied, with a low rho threshold so the policy matters."""
    dst = root / "model"
    shutil.copytree(MODELS / GRID, dst)
    config = json.loads((dst / "config.json").read_text())
    config["rho_threshold"] = 0.3
    (dst / "config.json").write_text(json.dumps(config))
    return dst


def run_cli(root, name, *extra):
    out = root / name
    tr.main([*TINY, "--model-dir", str(root / "model"), "--out", str(out), "--json", *extra])
    return out


def theta(out):
    with np.load(out / "checkpoint.npz", allow_pickle=False) as data:
        return data["theta"].copy()


def log_rows(out):
    with (out / "log.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One uninterrupted 2-iteration in-process run, shared by the tests below."""
    root = tmp_path_factory.mktemp("train")
    model_copy(root)
    run_cli(root, "full", "--iterations", "2")
    return root


def test_help_explains_every_flag(capsys):
    with pytest.raises(SystemExit):
        tr.parse_args(["--help"])
    text = capsys.readouterr().out
    docs = tr._field_docs()
    for field in tr.Args.__dataclass_fields__:
        assert "--" + field.replace("_", "-") in text
        assert docs[field], f"Args.{field} has no docstring"


def test_two_iterations_in_process_write_checkpoint_log_and_plot(runs):
    out = runs / "full"
    assert {"checkpoint.npz", "checkpoint.json", "log.csv", "training_curve.png"} <= {p.name for p in out.iterdir()}
    meta = json.loads((out / "checkpoint.json").read_text())
    assert meta["iteration"] == 2 and meta["episodes"] == 8
    json.dumps(meta["rng_state"])  # JSON-able generator state
    rows = log_rows(out)
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert list(rows[0]) == LOG_FIELDS
    for r in rows[1:]:
        assert 0 < float(r["mean_fitness"]) <= float(r["max_fitness"]) <= 30
        assert float(r["validation_return"]) > 0 and float(r["env_steps_per_s"]) > 0
    with np.load(out / "checkpoint.npz") as ck:
        assert not np.array_equal(ck["theta"], params_to_flat({k[9:]: ck[k] for k in ck.files if k[:9] == "template_"}))


def test_export_writes_loadable_learned_policy(runs):
    model = runs / "model"
    config = read_config(model)
    assert config["policy"] == "learned" and config["k"] == 20 and config["hidden"] == [8, 8, 8]
    agent = load_agent(env(GRID).action_space, model)
    assert type(agent.policy).__name__ == "MLPPolicy" and agent.k == 20
    obs = env(GRID).reset(seed=0)
    _, _, _, info = env(GRID).step(agent.act(obs, 0.0, False))
    assert not info["is_illegal"] and not info["is_ambiguous"]
    manifest = json.loads((model / "MANIFEST.json").read_text())
    assert manifest["training"]["data"]["iterations"] == 2
    assert set(manifest["training"]["files"]) == {"weights.npz", "config.json"}
    assert "action_table" in manifest  # earlier stages are kept
    best = json.loads((runs / "full" / "checkpoint.json").read_text())["best_iteration"]
    with np.load(runs / "full" / "checkpoint.npz") as ck:  # the exported θ is the best validated one
        assert np.array_equal(params_to_flat(load_params(model / "weights.npz")), ck["best_theta"])
    assert best in (0, 1, 2)


def test_resume_is_bit_identical(runs):
    out = run_cli(runs, "resumed", "--iterations", "1")
    assert json.loads((out / "checkpoint.json").read_text())["iteration"] == 1
    run_cli(runs, "resumed", "--iterations", "2", "--resume")
    assert np.array_equal(theta(out), theta(runs / "full"))
    assert [r["mean_fitness"] for r in log_rows(out)] == [r["mean_fitness"] for r in log_rows(runs / "full")]


def test_ray_workers_give_the_same_theta(runs):
    out = run_cli(runs, "ray", "--iterations", "2", "--workers", "2")
    assert np.array_equal(theta(out), theta(runs / "full"))
    assert len(log_rows(out)) == 3


def test_train_entry_point_from_init_weights(runs, tmp_path):
    shutil.copytree(runs / "model", tmp_path / "model")
    init = tmp_path / "init.npz"
    shutil.copy(runs / "model" / "weights.npz", init)
    kwargs = dict(pairs=1, episode_steps=10, noise_size=100000, validation_episodes=1, train_k=2)
    summary = tr.train(env(GRID), "t", 1, str(tmp_path / "model"), str(init), out=str(tmp_path / "run"), **kwargs)
    assert summary["iterations"] == 1 and summary["n_params"] == int(theta(tmp_path / "run").size)
    with np.load(init) as a, np.load(tmp_path / "run" / "checkpoint.npz") as b:
        assert np.array_equal(a["mean"], b["template_mean"])


def test_refusals(runs, tmp_path):
    with pytest.raises(ValueError, match="training seed"):
        tr.Args(seed=5)
    with pytest.raises(ValueError, match="pairs"):
        tr.Args(pairs=0)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        tr.main([*TINY, "--model-dir", str(runs / "model"), "--out", str(tmp_path / "none"), "--resume"])
    with pytest.raises(FileExistsError, match="--resume"):
        run_cli(runs, "full", "--iterations", "2")


def test_worker_mirrored_pair_at_zero_sigma_equals_validation(tmp_path):
    model = model_copy(tmp_path)
    n_features = extract(env(GRID).reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, model).table), (8, 8, 8))
    worker = RolloutWorker(GRID, model, net.to_params(), 3, 10000, 1)
    spec = EpisodeSpec(1, 10001, 40, 20)
    ((index, r_pos, r_neg, steps),) = worker.evaluate(net.get_flat(), [7], 0.0, [spec])
    assert index == 7 and r_pos == r_neg and steps == 40
    assert worker.validate(net.get_flat(), [spec]) == (r_pos, 20)
    assert worker.speed()["env_steps"] == 60 and worker.speed()["rollout_s"] > 0


def test_loss_fraction_and_chunks():
    class Obs:
        gen_p = np.array([60.0, 42.0])
        load_p = np.array([50.0, 50.0])

    assert loss_fraction(Obs) == pytest.approx(0.02)
    Obs.load_p = np.zeros(2)
    assert loss_fraction(Obs) == 0.0
    assert chunks(5, 2) == [slice(0, 2), slice(2, 5)]
    assert chunks(1, 3) == [slice(0, 1)]


def test_draw_specs_respect_seed_ranges():
    rng = np.random.default_rng(0)
    specs = tr.draw_specs(rng, {None: (3, 575)}, 50, 30, 10000, 50000)
    assert all(0 <= s.scenario < 3 and 10000 <= s.seed < 50000 and 0 <= s.start <= 545 for s in specs)
    val = tr.validation_specs({None: (3, 575)}, 4, 30)
    assert [s.seed for s in val] == [50000, 50001, 50002, 50003] and val == tr.validation_specs({None: (3, 575)}, 4, 30)


def test_worker_trains_the_topology_search_only(tmp_path):
    model = model_copy(tmp_path)
    config = json.loads((model / "config.json").read_text())
    config.update({"redispatch": True, "widen_when_lost": True})
    (model / "config.json").write_text(json.dumps(config))
    n_features = extract(env(GRID).reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, model).table), (8, 8, 8))
    agent = RolloutWorker(GRID, model, net.to_params(), 3, 10000, 1).agent
    assert not (agent.redispatch or agent.widen_when_lost)
