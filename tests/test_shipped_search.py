"""The shipped track-1 and track-2 agents search for real at critical states, within their budget.

The critical states are reached by playing do-nothing from evaluation seed 0 until a line reaches rho 0.95
(deterministic: the same state every run); the steps were found by doing exactly that.
"""

import time

import numpy as np
import pytest
from helpers import MODELS, SUBMISSION, env

from submission import make_agent
from submission.loader import load_agent

TRACK1, TRACK2 = "l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track2"
#: (env, mix, scenario index): do-nothing from seed 0 reaches max rho >= 0.95 at steps 407, 195, 397, 149, 148
CRITICAL = [(TRACK1, None, 0), (TRACK1, None, 1), (TRACK2, "x1", 1), (TRACK2, "x2.5", 0), (TRACK2, "x2.5", 1)]


def critical_state(name, mix, scenario, threshold=0.95):
    made = env(name)
    e = made[mix] if mix else made
    e.set_id(scenario)
    obs = e.reset(seed=0)
    while obs.rho.max() < threshold:
        obs, _, done, _ = e.step(e.action_space({}))
        assert not done, "do-nothing ended before a critical state"
    return e, obs


@pytest.mark.parametrize("name, mix, scenario", CRITICAL, ids=[f"{n[-6:]}-{m}-{s}" for n, m, s in CRITICAL])
def test_shipped_agent_searches_at_a_critical_state(name, mix, scenario):
    e, obs = critical_state(name, mix, scenario)
    agent = make_agent(e, SUBMISSION)
    action = agent.act(obs, 0.0, False)
    record = agent.step_records[-1]
    # the shipped configs screen the candidates (a batched power flow) and confirm the best few by simulate
    assert agent.n_searches == 1 and record["n_simulate"] + record["n_screened"] > 5, record
    assert agent.screen is not None and record["n_screened"] > 5 and record["n_simulate"] >= 2, record
    assert agent.n_fallbacks == 0 and agent.n_exceptions == 0, agent.first_traceback
    assert record["kind"] != "fallback" and record["risk_before"] >= 0.95
    _, _, _, info = e.step(action)
    assert not (info["is_illegal"] or info["is_ambiguous"])


def ending_simulate(real):
    """Every simulation ends the game (do-nothing and every candidate fail); records each call's duration."""
    durations = []

    def simulate(action, *args, **kwargs):
        start = time.perf_counter()
        sim_obs, reward, _, info = real(action, *args, **kwargs)
        durations.append(time.perf_counter() - start)
        return sim_obs, reward, True, info

    return simulate, durations


@pytest.mark.parametrize("cap", [1, 40])
def test_a_lost_state_stops_at_the_simulate_cap(cap):
    e, obs = critical_state(TRACK1, None, 1)
    agent = load_agent(e.action_space, MODELS / TRACK1, {"max_simulate_per_step": cap, "screen": False})
    obs.simulate, durations = ending_simulate(obs.simulate)
    assert agent.act(obs, 0.0, False) == e.action_space({})
    assert agent.step_records[-1]["n_simulate"] == len(durations) == cap and agent.step_records[-1]["budget_spent"]


def test_a_lost_state_returns_within_the_time_budget_plus_one_simulate():
    e, obs = critical_state(TRACK1, None, 1)
    budget_ms = 150.0
    agent = load_agent(e.action_space, MODELS / TRACK1, {"max_ms_per_step": budget_ms, "screen": False})
    obs.simulate, durations = ending_simulate(obs.simulate)
    start = time.perf_counter()
    agent.act(obs, 0.0, False)
    elapsed_ms = (time.perf_counter() - start) * 1000.0
    # without a budget this state costs the whole table plus every redispatch pair (> 600 simulations)
    assert 5 < len(durations) < 600 and agent.step_records[-1]["budget_spent"]
    slowest_ms = 1000.0 * max(durations)
    assert elapsed_ms <= budget_ms + slowest_ms + 50.0, (elapsed_ms, slowest_ms, np.median(durations))


def test_the_screened_search_of_a_lost_state_stays_within_the_cap():
    e, obs = critical_state(TRACK1, None, 1)
    agent = load_agent(e.action_space, MODELS / TRACK1, {"max_simulate_per_step": 12, "screen": True})
    obs.simulate, durations = ending_simulate(obs.simulate)
    agent.act(obs, 0.0, False)
    assert len(durations) == agent.step_records[-1]["n_simulate"] <= 12 and agent.n_fallbacks == 0
