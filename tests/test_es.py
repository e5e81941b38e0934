"""Hand-computed tests of the ES math (training/es.py): ranks, noise table, mirrored gradient, Adam, a toy run."""

import numpy as np
import pytest

from training.es import Adam, SharedNoiseTable, centered_ranks, es_gradient, perturb


def _table(values) -> SharedNoiseTable:
    table = SharedNoiseTable(len(values), seed=0)
    table.noise = np.asarray(values, dtype=np.float32)
    return table


# --- centered ranks -------------------------------------------------------------------------------------------


def test_centered_ranks_simple():
    np.testing.assert_array_equal(centered_ranks(np.array([3.0, 1.0, 2.0])), [0.5, -0.5, 0.0])


def test_centered_ranks_ties_share_average_rank():
    # ranks 0, 1 for the two 1s average to 0.5 → 0.5 / 2 - 0.5 = -0.25
    np.testing.assert_allclose(centered_ranks(np.array([1.0, 2.0, 1.0])), [-0.25, 0.5, -0.25])


def test_centered_ranks_2d_ranks_over_all_entries():
    x = np.array([[10.0, -1.0], [0.0, 5.0]])
    expected = np.array([[3, 0], [1, 2]]) / 3 - 0.5
    out = centered_ranks(x)
    assert out.shape == (2, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out, expected, rtol=1e-6)


def test_centered_ranks_ignore_scale():
    x = np.array([0.1, 5.0, -3.0, 2.0])
    np.testing.assert_array_equal(centered_ranks(x), centered_ranks(1000 * x + 7))


# --- noise table ----------------------------------------------------------------------------------------------


def test_noise_table_is_seeded():
    a, b, c = SharedNoiseTable(1000, 3), SharedNoiseTable(1000, 3), SharedNoiseTable(1000, 4)
    np.testing.assert_array_equal(a.noise, b.noise)
    assert not np.array_equal(a.noise, c.noise)
    assert a.noise.dtype == np.float32


def test_wrap_uses_the_array_without_copying_it():
    built = SharedNoiseTable(100, 3)
    frozen = built.noise.copy()
    frozen.flags.writeable = False  # as an array from Ray's object store arrives
    table = SharedNoiseTable.wrap(frozen, 3)
    assert table.noise is frozen and table.size == 100 and table.seed == 3
    np.testing.assert_array_equal(table.get(10, 5), built.get(10, 5))
    for bad in (np.zeros(4, np.float64), np.zeros((2, 2), np.float32), np.zeros(0, np.float32)):
        with pytest.raises(ValueError, match="1-D float32"):
            SharedNoiseTable.wrap(bad, 0)


def test_noise_get_is_a_view_of_the_right_slice():
    table = SharedNoiseTable(100, 0)
    eps = table.get(10, 7)
    assert eps.shape == (7,) and eps.dtype == np.float32
    np.testing.assert_array_equal(eps, table.noise[10:17])
    assert np.shares_memory(eps, table.noise)
    with pytest.raises(IndexError):
        table.get(95, 7)


def test_sample_index_is_valid_and_seeded():
    table = SharedNoiseTable(50, 0)
    first = [table.sample_index(np.random.default_rng(1), 10) for _ in range(3)]
    assert len(set(first)) == 1
    rng = np.random.default_rng(2)
    assert all(0 <= table.sample_index(rng, 50) <= 0 for _ in range(5))
    with pytest.raises(ValueError):
        table.sample_index(rng, 51)


def test_perturb_is_mirrored():
    table = _table([1.0, 2.0, 3.0, 4.0])
    plus, minus = perturb(np.array([0.0, 1.0], np.float32), table, 1, 0.5)
    np.testing.assert_array_equal(plus, [1.0, 2.5])
    np.testing.assert_array_equal(minus, [-1.0, -0.5])


# --- gradient -------------------------------------------------------------------------------------------------


def test_es_gradient_hand_computed():
    # returns [[3, 1], [0, 2]] rank to [[3, 1], [0, 2]] / 3 - 0.5; weights R+ - R- = [2/3, -2/3]
    # Σ w ε = 2/3 [1, 2] - 2/3 [3, 4] = [-4/3, -4/3]; / (2 · 2 pairs · σ=0.5) = [-2/3, -2/3]
    table = _table([1.0, 2.0, 3.0, 4.0, 5.0])
    g = es_gradient(np.array([3.0, 0.0]), np.array([1.0, 2.0]), np.array([0, 2]), table, sigma=0.5, dim=2)
    assert g.dtype == np.float32 and g.shape == (2,)
    np.testing.assert_allclose(g, [-2 / 3, -2 / 3], rtol=1e-6)


def test_es_gradient_zero_for_symmetric_returns():
    table = SharedNoiseTable(200, 0)
    r = np.array([5.0, -1.0, 3.0, 5.0])
    g = es_gradient(r, r.copy(), np.array([0, 17, 40, 90]), table, sigma=0.1, dim=30)
    np.testing.assert_array_equal(g, np.zeros(30, np.float32))


def test_es_gradient_points_uphill_on_a_linear_return():
    table = SharedNoiseTable(10_000, 0)
    rng = np.random.default_rng(0)
    w = np.array([1.0, -2.0, 0.5], np.float32)
    idx = np.array([table.sample_index(rng, 3) for _ in range(200)])
    pos = np.array([w @ table.get(i, 3) for i in idx])
    g = es_gradient(pos, -pos, idx, table, sigma=1.0, dim=3)
    assert np.dot(g, w) / (np.linalg.norm(g) * np.linalg.norm(w)) > 0.9


def test_es_gradient_rejects_bad_inputs():
    table = SharedNoiseTable(100, 0)
    with pytest.raises(ValueError):
        es_gradient(np.array([1.0, 2.0]), np.array([1.0]), np.array([0, 1]), table, 0.1, 5)
    with pytest.raises(ValueError):
        es_gradient(np.array([np.nan]), np.array([1.0]), np.array([0]), table, 0.1, 5)


# --- Adam -----------------------------------------------------------------------------------------------------


def test_adam_first_step_is_lr_times_sign():
    opt = Adam(3, lr=0.1, eps=1e-12)
    theta = np.array([1.0, 1.0, 1.0], np.float32)
    new = opt.update(theta, np.array([2.0, -0.5, 0.0], np.float32))  # ascent direction
    np.testing.assert_allclose(new, [1.1, 0.9, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(theta, [1.0, 1.0, 1.0])  # not modified in place
    assert opt.t == 1


def test_adam_constant_gradient_keeps_step_size():
    opt = Adam(1, lr=0.01, eps=1e-12)
    theta = np.zeros(1, np.float32)
    for _ in range(5):
        theta = opt.update(theta, np.array([3.0], np.float32))
    np.testing.assert_allclose(theta, [0.05], rtol=1e-5)


def test_adam_weight_decay_shrinks_theta():
    # g = 0: the loss gradient is l2coeff · θ, so the first step moves each entry lr toward 0
    opt = Adam(2, lr=0.1, eps=1e-12, l2coeff=0.005)
    new = opt.update(np.array([1.0, -2.0], np.float32), np.zeros(2, np.float32))
    np.testing.assert_allclose(new, [0.9, -1.9], rtol=1e-6)


def test_adam_state_round_trip():
    a, b = Adam(2, lr=0.1), Adam(2, lr=0.1)
    theta = np.array([0.5, -0.5], np.float32)
    theta = a.update(theta, np.array([1.0, 2.0], np.float32))
    b.load_state_dict({k: v.copy() for k, v in a.state_dict().items()})
    g = np.array([-1.0, 0.3], np.float32)
    np.testing.assert_array_equal(a.update(theta, g), b.update(theta, g))


# --- end to end -----------------------------------------------------------------------------------------------


def _run_es(seed: int, iterations: int = 150) -> tuple[np.ndarray, list[float]]:
    """Maximise -||θ - θ*||² on a 5-D quadratic with mirrored ES + Adam."""
    target = np.array([1.0, -2.0, 0.5, 3.0, -1.0], np.float32)

    def ret(t):
        return -float(np.sum((t - target) ** 2))

    table = SharedNoiseTable(10_000, seed)
    rng = np.random.default_rng(seed)
    opt = Adam(5, lr=0.1)
    theta = np.zeros(5, np.float32)
    history = []
    for _ in range(iterations):
        idx = np.array([table.sample_index(rng, 5) for _ in range(10)])
        pairs = [perturb(theta, table, int(i), 0.1) for i in idx]
        pos = np.array([ret(p) for p, _ in pairs])
        neg = np.array([ret(m) for _, m in pairs])
        theta = opt.update(theta, es_gradient(pos, neg, idx, table, 0.1, 5))
        history.append(ret(theta))
    return theta, history


def test_es_converges_on_a_quadratic_and_is_seeded():
    theta, history = _run_es(seed=0)
    assert history[-1] > -0.05 and history[0] < -10
    theta2, history2 = _run_es(seed=0)
    np.testing.assert_array_equal(theta, theta2)
    assert history == history2
