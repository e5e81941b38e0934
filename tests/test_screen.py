"""The batched power-flow screen (submission/screen.py, issue 8) against obs.simulate on real bundled grids."""

import copy
import json
import logging
import math
import pickle
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from submission import screen as screen_module
from submission.actions import ActionTable
from submission.risk import max_rho
from submission.screen import Screen
from tests.helpers import MODELS, env
from training.scenarios import make_env

TRACK1 = "l2rpn_neurips_2020_track1"
CASE14 = "l2rpn_case14_sandbox"


@pytest.fixture(scope="module")
def case14():
    e = env(CASE14).copy()
    table = ActionTable(MODELS / CASE14 / "actions.json", e.action_space)
    return e, table, Screen.build(e.action_space, table.actions, e.parameters)


@pytest.fixture(scope="module")
def track1():
    e = env(TRACK1).copy()
    table = ActionTable(MODELS / TRACK1 / "actions.json", e.action_space)
    return e, table, Screen.build(e.action_space, table.actions, e.parameters)


def simulated(obs, action):
    """obs.simulate's risk (inf when the game ends), or None when it refuses the action (the screen ranks only)."""
    sim_obs, _, done, info = obs.simulate(action)
    if info["is_illegal"] or info["is_ambiguous"]:
        return None
    return math.inf if done else max_rho(sim_obs.rho)


def assert_matches(obs, result, actions, tol=1e-5):
    """Every supported row agrees with simulate (both inf, or within tol); the argmin over them is the same."""
    sim = np.array([np.nan if (r := simulated(obs, a)) is None else r for a in actions])
    rows = result.supported & ~np.isnan(sim)
    assert rows.sum() > 0
    screened, truth = result.risk[rows], sim[rows]
    assert np.array_equal(np.isinf(screened), np.isinf(truth))
    finite = np.isfinite(truth)
    np.testing.assert_allclose(screened[finite], truth[finite], atol=tol, rtol=0)
    assert truth[np.argmin(screened)] <= truth.min() + 1e-6  # the same best (or one exactly as good)
    return sim


def stepped(e, seed, actions):
    """Reset ``e`` on its first scenario with ``seed``, play ``actions`` (None: do nothing); the last observation."""
    obs = e.reset(seed=seed, options={"time serie id": 0})
    for a in actions:
        obs, _, done, _ = e.step(e.action_space() if a is None else a)
        assert not done
    return obs


def test_case14_table_matches_simulate_on_two_states(case14):
    e, table, screen = case14
    indices = list(range(len(table)))
    obs = stepped(e, 0, [])
    result = screen.score(obs, table.actions, indices)
    assert result.n_rows >= result.supported.sum() > 0.9 * len(table)
    assert_matches(obs, result, table.actions)
    best = int(np.nanargmin(result.risk))
    obs = stepped(e, 0, [table[best], None, None])  # a non-reference topology
    assert np.any(obs.topo_vect > 1)
    assert_matches(obs, screen.score(obs, table.actions, indices), table.actions)


def test_losses_match_simulate(case14):
    e, table, screen = case14
    obs = stepped(e, 1, [None])
    result = screen.score(obs, table.actions[:10], list(range(10)))
    for action, losses in zip(table.actions[:10], result.losses, strict=True):
        sim_obs, _, done, _ = obs.simulate(action)
        if not done and np.isfinite(losses):
            assert losses == pytest.approx(float(sim_obs.gen_p.sum() - sim_obs.load_p.sum()), abs=1e-3)


def test_track1_table_matches_simulate_slack_moves_included(track1):
    e, table, screen = track1
    obs = stepped(e, 0, [])
    result = screen.score(obs, table.actions, list(range(len(table))))
    assert result.supported.all()
    moves = [i for i in range(len(table)) if np.any(np.asarray(table[i].set_bus)[screen._slack_pos] == 2)]
    assert moves  # the slack generator to the other busbar: screened as the rest of its substation moving
    sample = sorted({*moves, *range(0, len(table), 4)})
    assert_matches(obs, screen.score(obs, [table[i] for i in sample], sample), [table[i] for i in sample])
    best = int(np.nanargmin(result.risk))
    obs = stepped(e, 0, [table[best], None])  # a non-reference topology
    assert_matches(obs, screen.score(obs, [table[i] for i in sample], sample), [table[i] for i in sample])


def test_unsupported_rows_are_nan_and_leave_the_others_alone(track1):
    e, table, screen = track1
    obs = stepped(e, 0, [])
    alone = screen.score(obs, table.actions[:2], [0, 1])  # first: the screen finds the slack at its first state
    slack_off = e.action_space({"set_bus": np.where(np.arange(obs.dim_topo) == screen._slack_pos[0], -1, 0)})
    result = screen.score(obs, [table[0], slack_off, table[1]], [0, None, 1])
    assert result.supported.tolist() == [True, False, True] and np.isnan(result.risk[1])
    np.testing.assert_allclose(result.risk[[0, 2]], alone.risk, atol=1e-12)


def line_on_bus2_disconnected(e, table, screen):
    """A track-1 state where a line last connected on bus 2 is out and out of cooldown, observed every step."""
    space = e.action_space
    ends = np.stack([space.line_or_pos_topo_vect, space.line_ex_pos_topo_vect], axis=1)
    ranked = np.argsort(screen.score(stepped(e, 0, []), table.actions, list(range(len(table)))).risk)
    for index in ranked[:20]:
        lines = np.flatnonzero(np.any(np.asarray(table[index].set_bus)[ends] == 2, axis=1))
        after = stepped(e, 0, [table[index]]) if lines.size else None
        for line in lines:
            cut = space({"set_line_status": [(int(line), -1)]})
            sim_obs, _, done, _ = after.simulate(cut)
            if not done and sim_obs.rho.max() < 0.9:
                wait = [None] * (int(e.parameters.NB_TIMESTEP_COOLDOWN_LINE) + 1)
                return play_observed(e, screen, [table[index], cut, *wait]), int(line)
    raise AssertionError("no such state")


def play_observed(e, screen, plan):
    obs = e.reset(seed=0, options={"time serie id": 0})
    for a in plan:
        screen.observe(obs)
        obs, _, done, _ = e.step(e.action_space() if a is None else a)
        assert not done
    return obs


def test_reconnection_on_its_last_bus_and_reverts(track1):
    e, table, screen = track1
    obs, line = line_on_bus2_disconnected(e, table, screen)
    assert not obs.line_status[line] and obs.time_before_cooldown_line[line] == 0
    space = e.action_space
    reconnect = space({"set_line_status": [(line, 1)]})
    sub = int(np.flatnonzero(obs.topo_vect > 1)[0])  # a position on bus 2: revert its substation
    sub = int(np.searchsorted(np.cumsum(space.sub_info), sub, side="right"))
    start = int(np.sum(space.sub_info[:sub]))
    target = np.where(obs.topo_vect[start : start + space.sub_info[sub]] > 0, 1, 0)
    revert = space({"set_bus": {"substations_id": [(sub, target)]}})
    actions = [reconnect, revert, *table.actions[:40]]
    result = screen.score(obs, actions, [None, None, *range(40)])
    assert result.supported[:2].all()
    assert_matches(obs, result, actions)
    fresh = Screen.build(space, [], e.parameters)  # never saw the line connected: its last bus is unknown
    assert not fresh.score(obs, [reconnect]).supported[0]


def lose_line(space, action, *lines):
    """``action`` then the loss of ``lines``, as one grid2op action (a bus set on one of their ends is dropped)."""
    set_bus = np.asarray(action.set_bus).copy()
    for line in lines:
        set_bus[[space.line_or_pos_topo_vect[line], space.line_ex_pos_topo_vect[line]]] = 0
    return space({"set_bus": set_bus, "set_line_status": [(int(line), -1) for line in lines]})


def test_contingency_columns_match_simulate_of_the_line_loss(case14):
    e, table, screen = case14
    obs = stepped(e, 2, [None])
    actions, lines = [e.action_space(), *table.actions[:12]], [int(c) for c in np.argsort(-obs.rho)[:3]]
    result = screen.score(obs, actions, [None, *range(12)], contingencies=lines)
    assert result.contingency_risk.shape == (13, 3)
    compared = 0
    for j, line in enumerate(lines):
        for i, action in enumerate(actions):
            truth = simulated(obs, lose_line(e.action_space, action, line))
            if truth is None or not result.supported[i]:
                continue
            assert np.isinf(truth) == np.isinf(result.contingency_risk[i, j])
            if np.isfinite(truth):
                assert result.contingency_risk[i, j] == pytest.approx(truth, abs=1e-5)
            compared += 1
    assert compared >= 10


def test_an_outage_of_lines_lost_together_matches_simulate_of_both_losses(case14):
    """Lines whose maintenance starts on the same step are one contingency: the screen loses them together, as
    obs.simulate does with both disconnected (in an env whose rules allow two line status changes a step); a single
    line given as an int or a one-line tuple is the same column."""
    _, table, screen = case14
    params = env(CASE14).parameters
    params.MAX_LINE_STATUS_CHANGED = 2
    relaxed = make_env(CASE14, param=params)
    obs = stepped(relaxed, 2, [None])
    pair = tuple(int(c) for c in np.argsort(-obs.rho)[:2])
    actions = [relaxed.action_space(), *table.actions[:12]]
    result = screen.score(obs, actions, [None, *range(12)], contingencies=[pair, pair[0], (pair[0],)])
    np.testing.assert_allclose(result.contingency_risk[:, 1], result.contingency_risk[:, 2], atol=1e-9)
    compared = differs = 0
    for i, action in enumerate(actions):
        both = lose_line(relaxed.action_space, action, *pair)
        truth = simulated(obs, both)
        if truth is None or not result.supported[i]:
            continue
        assert np.isinf(truth) == np.isinf(result.contingency_risk[i, 0])
        if np.isfinite(truth):
            assert result.contingency_risk[i, 0] == pytest.approx(truth, abs=1e-5)
        differs += not np.isclose(result.contingency_risk[i, 0], result.contingency_risk[i, 1], atol=1e-3)
        compared += 1
    assert compared >= 10 and differs >= 10  # both lost is not the first one lost
    relaxed.close()


def test_lines_maintenance_takes_out_next_step_are_out_in_every_row(track1):
    e, table, screen = track1
    ahead = np.asarray(stepped(e, 0, []).time_next_maintenance)
    line = int(np.argmin(np.where(ahead > 1, ahead, 10**6)))  # the first planned maintenance
    e.fast_forward_chronics(int(ahead[line]) - 1)
    obs = e.get_obs()
    assert obs.time_next_maintenance[line] == 1 and obs.line_status[line]
    sample = list(range(0, len(table), 5))
    result = screen.score(obs, [table[i] for i in sample], sample)
    ends = [e.action_space.line_or_pos_topo_vect[line], e.action_space.line_ex_pos_topo_vect[line]]
    touching = [bool(np.asarray(table[i].set_bus)[ends].any()) for i in sample]
    assert np.array_equal(~result.supported, touching)
    assert_matches(obs, result, [table[i] for i in sample])


def test_redispatch_within_ramps_is_exact_beyond_unsupported(track1):
    e, _, screen = track1
    space, obs = e.action_space, stepped(e, 0, [])
    gens = np.flatnonzero(space.gen_redispatchable)
    up = np.minimum(space.gen_max_ramp_up, space.gen_pmax - obs.gen_p)
    down = np.minimum(space.gen_max_ramp_down, obs.gen_p - space.gen_pmin)
    pairs = [(a, b) for a in gens for b in gens if a != b and min(up[a], down[b]) > 1.0][:12]
    shifts = [space({"redispatch": [(int(a), 0.5), (int(b), -0.5)]}) for a, b in pairs]
    too_far = space({"redispatch": [(int(pairs[0][0]), float(space.gen_max_ramp_up[pairs[0][0]]) + 5.0)]})
    result = screen.score(obs, [*shifts, too_far])
    assert result.supported[:-1].sum() >= 6 and not result.supported[-1]
    assert_matches(obs, SimpleNamespace(risk=result.risk[:-1], supported=result.supported[:-1]), shifts)


def test_bad_rows_are_marked_and_do_not_break_the_batch(case14):
    e, table, screen = case14
    obs = stepped(e, 0, [])
    lone_load = e.action_space({"set_bus": {"loads_id": [(1, 2)]}})  # a load alone on a bus: game over
    change = e.action_space({"change_bus": {"loads_id": [1]}})
    actions = [table[0], change, "not an action", lone_load, table[1]]
    result = screen.score(obs, actions, [0, None, None, None, 1])
    assert result.supported.tolist() == [True, False, False, True, True]
    assert np.isnan(result.risk[1:3]).all() and result.risk[3] == math.inf
    assert simulated(obs, lone_load) == math.inf
    alone = screen.score(obs, [table[0], table[1]], [0, 1])
    np.testing.assert_allclose(result.risk[[0, 4]], alone.risk, atol=1e-12)
    assert screen.score(obs, []).risk.shape == (0,)


def test_not_a_lightsim_backend_leaves_every_row_to_simulate(case14, monkeypatch):
    e, table, _ = case14
    screen = Screen.build(e.action_space, table.actions[:3], e.parameters)
    monkeypatch.setattr(screen._ls, "LightSimBackend", type("OtherBackend", (), {}))
    result = screen.score(stepped(e, 0, []), table.actions[:3], [0, 1, 2], contingencies=[0])
    assert not result.supported.any() and np.isnan(result.risk).all() and result.n_rows == 0
    assert np.isnan(result.contingency_risk).all()


def test_build_without_lightsim2grid_returns_none_and_warns(case14, monkeypatch, caplog):
    e, table, _ = case14
    monkeypatch.setattr(screen_module, "_warned", set())
    monkeypatch.setitem(sys.modules, "lightsim2grid", None)  # the import now raises ImportError
    with caplog.at_level(logging.WARNING, logger="submission.screen"):
        assert Screen.build(e.action_space, table.actions) is None
        assert Screen.build(e.action_space, table.actions) is None
    warnings = [r for r in caplog.records if "lightsim2grid cannot be imported" in r.getMessage()]
    assert len(warnings) == 1


def test_a_stressed_state_matches_simulate(track1):
    """Max rho 2.4 with three lines out and overflow counters at 2 (track-1 seed 35, step 136 of do-nothing):
    rows there need the flat-start retry and the protection counters to agree with simulate."""
    e, table, screen = track1
    obs = e.reset(seed=35, options={"time serie id": 1})
    while obs.current_step < 136:
        obs, _, done, _ = e.step(e.action_space())
        assert not done
    assert obs.rho.max() > 2 and obs.timestep_overflow.max() >= 2
    sample = list(range(0, len(table), 2))
    assert_matches(obs, screen.score(obs, [table[i] for i in sample], sample), [table[i] for i in sample])


def test_benchmark_runs_and_reports_figures(tmp_path):
    from benchmarks.screen import main

    out = tmp_path / "screen.json"
    args = ["--states", "1", "--sources", "track1", "--seeds", "0", "--rho", "0.5", "--per-episode", "1"]
    assert main([*args, "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    figures = doc["summary"]["all"]
    assert figures["states"] == 1 and figures["candidates_per_state"] > 100
    assert figures["screen_ms_per_row"] > 0 and figures["ratio"] > 1 and figures["delta_max"] < 1e-5
    assert figures["same_decision_M5"] == 1.0 and len(doc["states"]) == 1
    with pytest.raises(SystemExit):
        main(["--seeds", "100"])  # reserved seeds are refused


def test_a_screen_copies_and_pickles_by_building_again(case14):
    e, table, screen = case14
    obs = stepped(e, 0, [])
    expected = screen.score(obs, table.actions[:5], list(range(5))).risk
    for other in (copy.deepcopy(screen), pickle.loads(pickle.dumps(screen))):
        np.testing.assert_allclose(other.score(obs, table.actions[:5], list(range(5))).risk, expected, atol=1e-12)


def test_the_screens_of_one_observation_share_its_state(case14, monkeypatch):
    e, table, screen = case14
    obs = stepped(e, 2, [None])
    screen.score(obs, table.actions[:5], list(range(5)))  # the simulator exists from here on
    calls, real = [], type(screen._sim).set_state
    monkeypatch.setattr(type(screen._sim), "set_state", lambda sim, *a, **k: calls.append(1) or real(sim, *a, **k))
    first = screen.score(obs, table.actions, list(range(len(table))))
    again = screen.score(obs, table.actions[:5], list(range(5)))
    assert calls == []  # the same state, no new one (a batch of other rows solves to the same rho within 1e-6)
    np.testing.assert_allclose(again.risk, first.risk[:5], atol=1e-6, rtol=0)
    later = stepped(e, 2, [None, None])
    screen.score(later, table.actions[:5], list(range(5)))
    assert calls == [1]  # another observation: its own state
    assert_matches(later, screen.score(later, table.actions, list(range(len(table)))), table.actions)
