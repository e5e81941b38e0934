"""training/model.py against submission/policy.py: same logits on real observations, θ and npz round trips."""

import grid2op
import numpy as np
import pytest
import torch
from lightsim2grid import LightSimBackend

from submission.features import DEFAULT_ATTRIBUTES, extract
from submission.policy import MLPPolicy, load_params
from training.model import PolicyNet, flat_to_params, normalisation_stats, params_to_flat

N_ACTIONS = 7
HIDDEN = (32, 16, 8)


@pytest.fixture(scope="module")
def features() -> np.ndarray:
    """Feature vectors of a few do-nothing steps on the case-14 sandbox (seed 10000)."""
    env = grid2op.make("l2rpn_case14_sandbox", test=True, backend=LightSimBackend())
    try:
        env.seed(10000)
        obs = env.reset()
        rows = [extract(obs, DEFAULT_ATTRIBUTES)]
        for _ in range(5):
            obs, _, done, _ = env.step(env.action_space({}))
            assert not done
            rows.append(extract(obs, DEFAULT_ATTRIBUTES))
    finally:
        env.close()
    return np.stack(rows)


@pytest.fixture
def net(features) -> PolicyNet:
    torch.manual_seed(0)
    mean, std = normalisation_stats(features)
    return PolicyNet(features.shape[1], N_ACTIONS, HIDDEN, mean, std)


def test_normalisation_stats_floor_constant_features():
    x = np.array([[1.0, 5.0, 0.0], [3.0, 5.0, 1e-5]])
    mean, std = normalisation_stats(x)
    assert mean.dtype == std.dtype == np.float32
    np.testing.assert_allclose(mean, [2.0, 5.0, 5e-6], rtol=1e-6)
    np.testing.assert_allclose(std, [1.0, 1.0, 1.0])  # first is 1 exactly; the others are floored
    with pytest.raises(ValueError):
        normalisation_stats(np.zeros(3))


def test_numpy_policy_matches_torch_on_real_observations(net, features):
    params = net.to_params()
    assert all(v.dtype == np.float32 for v in params.values())
    assert params["W0"].shape == (features.shape[1], HIDDEN[0]) and params["b3"].shape == (N_ACTIONS,)
    policy = MLPPolicy(params, DEFAULT_ATTRIBUTES)
    with torch.no_grad():
        logits_t = net(torch.from_numpy(features)).numpy()
        probs_t = torch.softmax(net(torch.from_numpy(features)), dim=-1).numpy()
    for row, lt, pt in zip(features, logits_t, probs_t, strict=True):
        z = policy.logits(row)
        np.testing.assert_allclose(z, lt, atol=1e-5, rtol=1e-5)
        p = np.exp(z - z.max())
        np.testing.assert_allclose(p / p.sum(), pt, atol=1e-5)


def test_scores_on_an_observation_match_torch(net):
    env = grid2op.make("l2rpn_case14_sandbox", test=True, backend=LightSimBackend())
    try:
        env.seed(10000)
        obs = env.reset()
        scores = MLPPolicy(net.to_params(), DEFAULT_ATTRIBUTES).scores(obs)
    finally:
        env.close()
    with torch.no_grad():
        expected = torch.softmax(net(torch.from_numpy(extract(obs, DEFAULT_ATTRIBUTES))), dim=-1).numpy()
    np.testing.assert_allclose(scores, expected, atol=1e-5)


def test_flat_round_trip(net):
    theta = net.get_flat()
    assert theta.dtype == np.float32 and theta.shape == (net.n_params,)
    params = net.to_params()
    np.testing.assert_array_equal(params_to_flat(params), theta)
    # documented order: W0 (in, out) C-order first
    np.testing.assert_array_equal(theta[: params["W0"].size], params["W0"].ravel())

    new = np.random.default_rng(0).standard_normal(net.n_params).astype(np.float32)
    net.set_flat(new)
    np.testing.assert_array_equal(net.get_flat(), new)
    from_numpy = flat_to_params(new, params)
    for k, v in net.to_params().items():
        np.testing.assert_array_equal(from_numpy[k], v)


def test_flat_to_params_drives_the_numpy_policy(net, features):
    policy = MLPPolicy(net.to_params(), DEFAULT_ATTRIBUTES)
    theta = net.get_flat() + np.float32(0.01) * np.ones(net.n_params, np.float32)
    policy.set_params(flat_to_params(theta, net.to_params()))
    net.set_flat(theta)
    with torch.no_grad():
        expected = net(torch.from_numpy(features[0])).numpy()
    np.testing.assert_allclose(policy.logits(features[0]), expected, atol=1e-5, rtol=1e-5)


def test_bad_theta_is_rejected(net):
    with pytest.raises(ValueError, match="float32"):
        net.set_flat(net.get_flat().astype(np.float64))
    with pytest.raises(ValueError, match="entries"):
        net.set_flat(net.get_flat()[:-1])


def test_export_npz_loads_without_pickle(net, features, tmp_path):
    path = net.export_npz(tmp_path / "weights.npz")
    with np.load(path, allow_pickle=False) as data:
        assert sorted(data.files) == sorted(["mean", "std"] + [f"{p}{i}" for i in range(4) for p in "Wb"])
    params = load_params(path)
    policy = MLPPolicy(params, DEFAULT_ATTRIBUTES)
    assert policy.n_actions == N_ACTIONS
    rebuilt = PolicyNet.from_params(params)
    assert rebuilt.hidden == HIDDEN and rebuilt.n_features == features.shape[1]
    np.testing.assert_array_equal(rebuilt.get_flat(), net.get_flat())
    with torch.no_grad():
        np.testing.assert_array_equal(rebuilt(torch.from_numpy(features)), net(torch.from_numpy(features)))


def test_constructor_validates():
    with pytest.raises(ValueError, match="hidden"):
        PolicyNet(4, 2, (8, 8))
    with pytest.raises(ValueError, match="std"):
        PolicyNet(4, 2, (8, 8, 8), np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="shape"):
        PolicyNet(4, 2, (8, 8, 8), np.zeros(3), np.ones(3))
