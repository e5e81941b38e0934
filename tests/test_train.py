"""End-to-end tests of the ES learner (training/train.py) and its rollout workers on l2rpn_case14_sandbox.

Tiny settings throughout (2 pairs, 30-step episodes, 8-wide layers). The copied model folder lowers the
agent's ``rho_threshold`` so it searches on most steps (the policy then changes the returns and θ really moves) and
ships K = 3, which the rollouts play as shipped (no ``--train-k``). The Ray tests are in test_train_ray.py.
"""

import csv
import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import MODELS, env

from submission.features import extract
from submission.loader import load_agent, read_config
from submission.policy import load_params
from training import artifacts, episodes, train_args
from training import train as tr
from training.artifacts import LOG_FIELDS, load_checkpoint
from training.es import SharedNoiseTable
from training.model import PolicyNet, params_to_flat
from training.workers import EpisodeSpec, RolloutWorker, cost_fraction

GRID = "l2rpn_case14_sandbox"
TINY = ["--env", GRID, "--pairs", "2", "--episode-steps", "30", "--hidden", "8", "8", "8"]
TINY += ["--noise-size", "100000", "--validate-every", "1", "--validation-episodes", "2", "--norm-steps", "60"]


def model_copy(root, name="model", **changes):
    """The repo's case14 model folder, copied, with a low rho threshold so the policy matters, and K = 3."""
    dst = root / name
    shutil.copytree(MODELS / GRID, dst)
    config = json.loads((dst / "config.json").read_text())
    config.update({"rho_threshold": 0.3, "k": 3, **changes})
    (dst / "config.json").write_text(json.dumps(config))
    return dst


def meta(out):
    return load_checkpoint(out)[1]


def run_cli(root, name, *extra):
    out = root / name
    tr.main([*TINY, "--model-dir", str(root / "model"), "--out", str(out), "--json", *extra])
    return out


def theta(out):
    return load_checkpoint(out)[0]["theta"]


def log_rows(out):
    with (out / "log.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One uninterrupted 2-iteration in-process run, shared by the tests below (model0: the folder before export)."""
    root = tmp_path_factory.mktemp("train")
    model_copy(root)
    model_copy(root, "model0")
    run_cli(root, "full", "--iterations", "2")
    return root


def test_help_explains_every_flag(capsys):
    with pytest.raises(SystemExit):
        tr.parse_args(["--help"])
    text = capsys.readouterr().out
    docs = train_args.field_docs()
    for field in tr.Args.__dataclass_fields__:
        assert "--" + field.replace("_", "-") in text
        assert docs[field], f"Args.{field} has no docstring"


def test_two_iterations_in_process_write_checkpoint_log_and_plot(runs):
    out = runs / "full"
    assert {p.name for p in out.iterdir()} == {"checkpoint.npz", "log.csv", "training_curve.png"}  # one checkpoint
    with np.load(out / "checkpoint.npz", allow_pickle=False) as ck:
        assert int(ck["iteration"]) == 2  # stamped
    info = meta(out)
    assert info["iteration"] == 2 and info["episodes"] == 8
    assert info["rollout_config"] == json.loads((runs / "model0" / "config.json").read_text())
    rows = log_rows(out)
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert list(rows[0]) == LOG_FIELDS
    for r in rows[1:]:
        assert 0 < float(r["mean_fitness"]) <= float(r["max_fitness"]) <= 30
        assert float(r["validation_return"]) > 0 and float(r["env_steps_per_s"]) > 0
    with np.load(out / "checkpoint.npz") as ck:
        assert not np.array_equal(ck["theta"], params_to_flat({k[9:]: ck[k] for k in ck.files if k[:9] == "template_"}))


def test_export_ships_the_config_the_rollouts_played(runs):
    model = runs / "model"
    config = read_config(model)
    shipped = json.loads((runs / "model0" / "config.json").read_text())
    assert config == {**shipped, "policy": "learned", "weights": "weights.npz", "hidden": [8, 8, 8]}
    agent = load_agent(env(GRID).action_space, model)
    assert type(agent.policy).__name__ == "MLPPolicy" and agent.settings.k == 3
    obs = env(GRID).reset(seed=0)
    _, _, _, info = env(GRID).step(agent.act(obs, 0.0, False))
    assert not info["is_illegal"] and not info["is_ambiguous"]
    manifest = json.loads((model / "MANIFEST.json").read_text())
    data = manifest["training"]["data"]
    assert data["iterations"] == 2 and data["rollout_overrides"] == {}
    assert data["rollout_config"] == {k: v for k, v in shipped.items() if k != "policy"}
    assert set(manifest["training"]["files"]) == {"weights.npz", "config.json"}
    assert "action_table" in manifest  # earlier stages are kept
    arrays, info = load_checkpoint(runs / "full")  # the exported θ is the best validated one
    assert np.array_equal(params_to_flat(load_params(model / "weights.npz")), arrays["best_theta"])
    assert info["best_iteration"] in (0, 1, 2)


def test_resume_is_bit_identical(runs):
    out = run_cli(runs, "resumed", "--iterations", "1")
    assert meta(out)["iteration"] == 1
    run_cli(runs, "resumed", "--iterations", "2", "--resume")
    assert np.array_equal(theta(out), theta(runs / "full"))
    assert [r["mean_fitness"] for r in log_rows(out)] == [r["mean_fitness"] for r in log_rows(runs / "full")]


class Killed(Exception):
    pass


def test_a_kill_before_the_checkpoint_is_published_resumes_bit_identically(runs, monkeypatch):
    publish, calls = artifacts._publish, []

    def killed_at_iteration_2(tmp, path):  # the checkpoint of iteration 2 is written, then the process "dies"
        calls.append(path.name)
        if calls.count("checkpoint.npz") == 3:  # iterations 0, 1, 2
            raise Killed(path)
        publish(tmp, path)

    monkeypatch.setattr(artifacts, "_publish", killed_at_iteration_2)
    with pytest.raises(Killed):
        run_cli(runs, "killed", "--iterations", "2")
    monkeypatch.undo()
    out = runs / "killed"
    assert meta(out)["iteration"] == 1 and (out / "checkpoint.tmp.npz").is_file()
    assert [r["iteration"] for r in log_rows(out)] == ["0", "1", "2"]  # the log row of 2 got out, the checkpoint not
    run_cli(runs, "killed", "--iterations", "2", "--resume")
    assert np.array_equal(theta(out), theta(runs / "full"))
    assert meta(out)["rng_state"] == meta(runs / "full")["rng_state"]
    assert [r["mean_fitness"] for r in log_rows(out)] == [r["mean_fitness"] for r in log_rows(runs / "full")]


def test_resume_refuses_other_flags_naming_them(runs):
    with pytest.raises(ValueError) as err:
        run_cli(runs, "full", "--iterations", "3", "--resume", "--seed", "10001", "--sigma", "0.05", "--train-k", "4")
    text = str(err.value)
    for part in ("--seed 10000 in the checkpoint, 10001 now", "--sigma 0.02", "0.05", "--train-k None", "4 now"):
        assert part in text
    assert "--pairs" not in text and "--iterations" not in text
    assert meta(runs / "full")["iteration"] == 2  # nothing was run


def test_resume_refuses_another_model_config_naming_the_keys(runs, tmp_path):
    model = model_copy(tmp_path, rho_threshold=0.5, redispatch=True)
    out = runs / "full"
    with pytest.raises(ValueError, match=r"'redispatch' False in the checkpoint's rollouts, True now.*'rho_threshold'"):
        tr.main([*TINY, "--model-dir", str(model), "--out", str(out), "--iterations", "3", "--resume"])
    with pytest.raises(ValueError, match="older two-file checkpoint"):
        np.savez(tmp_path / "checkpoint.npz", theta=np.zeros(3, np.float32))
        load_checkpoint(tmp_path)


def test_train_entry_point_from_init_weights(runs, tmp_path):
    shutil.copytree(runs / "model", tmp_path / "model")
    init = tmp_path / "init.npz"
    shutil.copy(runs / "model" / "weights.npz", init)
    kwargs = dict(pairs=1, episode_steps=10, noise_size=100000, validation_episodes=1, train_k=2)
    summary = tr.train(env(GRID), "t", 1, str(tmp_path / "model"), str(init), out=str(tmp_path / "run"), **kwargs)
    assert summary["iterations"] == 1 and summary["n_params"] == int(theta(tmp_path / "run").size)
    with np.load(init) as a:
        assert np.array_equal(a["mean"], load_checkpoint(tmp_path / "run")[0]["template_mean"])
    # --train-k is an explicit override: the rollouts played K = 2, so K = 2 ships, and MANIFEST.json says why
    assert read_config(tmp_path / "model")["k"] == 2
    data = json.loads((tmp_path / "model" / "MANIFEST.json").read_text())["training"]["data"]
    assert data["rollout_overrides"] == {"k": 2} and data["rollout_config"]["k"] == 2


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
    worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1))
    spec = EpisodeSpec(1, 10001, 40, 20)
    index, r_pos, r_neg, steps = worker.evaluate_pair(net.get_flat(), 7, 0.0, spec)
    assert index == 7 and r_pos == r_neg and steps == 40
    assert worker.evaluate_theta(net.get_flat(), spec) == (r_pos, 20)
    assert worker.speed()["env_steps"] == 60 and worker.speed()["rollout_s"] > 0


def test_rollouts_play_without_the_wall_clock_budget_and_count_the_steps_over_it(tmp_path):
    """A rollout is a pure function of its task: the shipped act budget (here 1 ms, which every searching step
    outruns) does not cut its searches short, so the returns are those of the default budget; the steps over it
    are counted."""
    n_features = extract(env(GRID).reset(seed=0), read_config(model_copy(tmp_path))["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, tmp_path / "model").table), (8, 8, 8))
    spec, played = EpisodeSpec(1, 10001, 0, 20), {}
    for name, ms in (("default", None), ("tight", 1.0)):
        model = model_copy(tmp_path, name, **({} if ms is None else {"max_ms_per_step": ms}))
        worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1))
        assert worker.agent.evaluate.budget.max_ms is None
        played[name] = (worker.evaluate_pair(net.get_flat(), 3, 0.05, spec), worker.speed()["over_budget_steps"])
    assert played["tight"][0] == played["default"][0]
    assert played["tight"][1] > 0 and played["default"][1] == 0


def test_cost_fraction_counts_losses_and_redispatch():
    class Obs:
        gen_p = np.array([60.0, 42.0])
        load_p = np.array([50.0, 50.0])
        actual_dispatch = np.array([3.0, -3.0])

    assert cost_fraction(Obs) == pytest.approx(0.08)  # (2 MW losses + 6 MW redispatched) / 100 MW
    Obs.load_p = np.zeros(2)
    assert cost_fraction(Obs) == 0.0


def test_draw_specs_respect_seed_ranges():
    rng = np.random.default_rng(0)
    specs = episodes.draw_specs(rng, {None: (3, 575)}, 50, 30, 10000, 50000)
    assert all(0 <= s.scenario < 3 and 10000 <= s.seed < 50000 and 0 <= s.start <= 545 for s in specs)
    val = episodes.random_validation_specs({None: (3, 575)}, 4, 30)
    assert [s.seed for s in val] == [50000, 50001, 50002, 50003]
    assert val == episodes.random_validation_specs({None: (3, 575)}, 4, 30)


def test_harvest_keeps_the_first_draws_with_a_moment_in_order():
    draws = [EpisodeSpec(0, 10000 + i, 0, 288) for i in range(10)]
    moment = {10001: 3, 10002: None, 10003: 20, 10004: 0, 10006: 9}
    seen = []

    def moments(batch):
        seen.append(len(batch))
        return [moment.get(s.seed) for s in batch]

    found, scanned = episodes.harvest(moments, draws, 3, lead=6, horizon=50)
    assert [(s.seed, s.warmup, s.max_steps) for s in found] == [(10001, 0, 50), (10003, 14, 64), (10004, 0, 50)]
    assert scanned == 6 and seen == [3, 3]  # batches of `wanted`: the choice does not depend on the workers
    args = SimpleNamespace(seed=10000, scan=288, lead=6, episode_steps=50)
    with pytest.raises(RuntimeError, match="critical moment"):
        episodes.training_episodes(np.random.default_rng(0), {None: (2, 100)}, lambda b: [None] * len(b), 2, args)


def test_random_episodes_skip_draws_whose_do_nothing_prefix_ends_the_game(tmp_path):
    """``--episodes random``: a draw handing over after do-nothing's game over would return 0 for both members of
    its pair; it is not used. The worker's check is the rollout's own prefix, and the choice is batch-ordered."""
    seen = []

    def playable(batch):
        seen.append(len(batch))
        return [s.seed % 3 != 0 for s in batch]

    draws = [EpisodeSpec(0, 10000 + i, 0, 30) for i in range(10)]
    found, scanned = episodes.keep_playable(playable, draws, 4)
    assert [s.seed for s in found] == [10000, 10001, 10003, 10004] and scanned == 8 and seen == [4, 4]
    val = episodes.random_validation_episodes({None: (3, 575)}, playable, 4, 30)
    assert all(s.seed % 3 for s in val) and val == [s for s in episodes.random_validation_specs({None: (3, 575)}, 6, 30)
                                                   if s.seed % 3]  # fmt: skip
    args = SimpleNamespace(seed=10000, episode_steps=30)
    with pytest.raises(RuntimeError, match="do-nothing prefix"):
        episodes.random_episodes(np.random.default_rng(0), {None: (2, 100)}, lambda b: [False] * len(b), 2, args)

    model = model_copy(tmp_path)
    n_features = extract(env(GRID).reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, model).table), (8, 8, 8))
    worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1))
    grid, do_nothing, end = worker.envs[None], worker.envs[None].action_space({}), None
    episodes.reset(grid, EpisodeSpec(0, 10000, 0, 2000))
    for t in range(1, 2000):  # case14's do-nothing ends this series' game before its end
        if grid.step(do_nothing)[2]:
            end = t
            break
    assert end is not None
    assert worker.playable(EpisodeSpec(0, 10000, end - 1, end + 30, warmup=end - 1))
    late = EpisodeSpec(0, 10000, end, end + 30, warmup=end)
    assert not worker.playable(late) and worker.play(late) == (0.0, 0)


def test_critical_episode_hands_over_lead_steps_before_the_moment_the_do_nothing_scan_found(tmp_path):
    """The scan stops at the first critical observation; the episode's do-nothing prefix replays it exactly
    (another "max step" included), so the agent takes over in the very state the scan saw ``lead`` steps earlier."""
    model = model_copy(tmp_path, rho_threshold=0.8)
    n_features = extract(env(GRID).reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, model).table), (8, 8, 8))
    worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1))
    grid, do_nothing = worker.envs[None], worker.envs[None].action_space({})
    raw = next(s for s in (EpisodeSpec(s % 2, 10000 + s, 40 * s, 200) for s in range(8))
               if (worker.critical_moment(s, 200) or 0) > s.start + 3)  # fmt: skip
    moment = worker.critical_moment(raw, 200)
    obs, trace = episodes.reset(grid, raw._replace(max_steps=1000)), []
    for _ in range(moment):
        trace.append(obs)
        obs, *_ = grid.step(do_nothing)
    lost = np.any(trace[-1].line_status & ~obs.line_status)
    assert max(float(o.rho.max()) for o in trace[raw.start :]) < 0.8 and (obs.rho.max() >= 0.8 or lost)
    (spec,), _ = episodes.harvest(lambda b: [worker.critical_moment(s, 200) for s in b], [raw], 1, 3, 20)
    assert spec.warmup == moment - 3 and spec.max_steps == moment - 3 + 20
    obs = episodes.reset(grid, spec)
    for _ in range(spec.warmup):
        obs, *_ = grid.step(do_nothing)
    assert np.array_equal(obs.rho, trace[spec.warmup].rho) and np.array_equal(
        obs.topo_vect, trace[spec.warmup].topo_vect
    )
    ret, steps = worker.evaluate_theta(net.get_flat(), spec)
    assert 0 < steps <= 20 and 0 < ret <= steps
    worker.evaluate_theta(net.get_flat(), EpisodeSpec(1, 10009, 30, 90, warmup=30))  # another episode between
    assert worker.evaluate_theta(net.get_flat(), spec) == (ret, steps)  # replays: no state carried over


@pytest.mark.parametrize("overrides", [None, {"k": 5}])
def test_worker_plays_the_config_as_it_ships(tmp_path, overrides):
    model = model_copy(tmp_path, redispatch=True, widen_rho=1.0, screen=True, confirm=2)
    n_features = extract(env(GRID).reset(seed=0), read_config(model)["features"]).size
    net = PolicyNet(n_features, len(load_agent(env(GRID).action_space, model).table), (8, 8, 8))
    worker = RolloutWorker(GRID, model, net.to_params(), SharedNoiseTable(10000, 1), overrides=overrides)
    agent = worker.agent
    settings = agent.settings
    assert settings.redispatch and settings.widen_rho == 1.0 and agent.screen is not None and settings.n_confirm == 2
    assert settings.k == (overrides or {"k": 3})["k"] and agent.policy is worker.policy
    assert worker.info()["config"] == {**read_config(model), **(overrides or {})}
    assert not worker.info()["noise_mapped"]  # in-process: the learner's own table, not a copy
    assert worker.evaluate_theta(net.get_flat(), EpisodeSpec(0, 10002, 0, 10))[1] == 10
