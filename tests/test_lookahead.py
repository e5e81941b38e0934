"""The look-ahead (issue 23): the opponent read from the env, the value by hand, the step model against grid2op,
do no harm, and the work budget's determinism under a slower clock."""

import time
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import MODELS, env

from submission import risk
from submission.loader import load_agent
from submission.lookahead import Horizon, Threat
from submission.pipeline import Pipeline, Settings, Step
from submission.scorer import Scored
from submission.search import Budget, Evaluator, SearchResult

CASE14, TRACK1, TRACK2 = "l2rpn_case14_sandbox", "l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track2"


def test_the_threat_is_the_env_opponent_s_settings():
    e = env(TRACK1)
    threat = Threat.from_env(e)
    settings = e.get_kwargs()["kwargs_opponent"]
    assert [e.name_line[i] for i in threat.lines] == settings["lines_attacked"]
    assert threat.normalization.tolist() == settings["rho_normalization"] and threat.period == 288
    assert Threat.from_env(env(CASE14)) is None  # no opponent
    assert Threat.from_env(env(TRACK2)["x1"]) is None


def test_odds_are_weighted_random_opponent_s():
    """grid2op's WeightedRandomOpponent: p ∝ rho / rho_normalization among the connected attackable lines."""
    threat = Threat(np.array([0, 2, 3]), np.array([0.5, 0.25, 1.0]), 288)
    obs = SimpleNamespace(rho=np.array([0.4, 9.0, 0.5, 0.8]), line_status=np.array([True, True, False, True]))
    assert threat.odds(obs) == pytest.approx([0.8 / 1.6, 0.0, 0.8 / 1.6])
    assert Horizon(12, 3, threat).attack_chance() == pytest.approx(12 / 288)
    lines, odds = Horizon(12, 3, threat).lines(obs)
    assert lines == [0, 3] and odds == pytest.approx([0.5, 0.5])


def test_expected_survival_by_hand():
    inf, nan = np.inf, np.nan
    first = np.array([0.9, 1.2, inf, 0.9, nan])
    settled = np.array([0.9, inf, inf, 0.9, 0.9])  # the 2nd cascades once its overload trips a line
    first_att = np.array([[1.1, 0.9], [1.3, 1.3], [inf, inf], [inf, 0.9], [0.9, 0.9]])
    settled_att = np.array([[1.05, 0.9], [inf, inf], [inf, inf], [inf, 0.9], [0.9, 0.9]])
    odds, chance, steps, allowed = np.array([0.25, 0.75]), 0.1, 12, 3
    got = risk.expected_survival(first, settled, first_att, settled_att, odds, chance, steps, allowed)
    assert got[0] == pytest.approx(12.0)  # overloaded after an attack, but the overloads settle
    assert got[1] == pytest.approx(0.9 * 3 + 0.1 * 3)  # cascades within the protections' 3 steps, attack or not
    assert got[2] == pytest.approx(0.0)  # the first power flow already ends the game
    assert got[3] == pytest.approx(0.9 * 12 + 0.1 * (0.25 * 0 + 0.75 * 12))  # the likelier attack is harmless
    assert np.isnan(got[4])  # not modelled
    no_attack = risk.expected_survival(first, settled, first_att, settled_att, np.zeros(0), 0.0, steps, allowed)
    assert no_attack[:4] == pytest.approx([12, 3, 0, 12])


def test_the_persisted_screen_is_what_grid2op_comes_to_when_nobody_acts():
    """Step model against grid2op (case14, over NB_TIMESTEP_OVERFLOW_ALLOWED + 1 steps): a line held above its limit
    trips after the allowed steps, the flows move onto the others; the persisted screen predicts that state from
    the first step (injections held at the forecast: the loads move a little over those steps)."""
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, {"screen": True}, parameters=e.parameters)
    e.set_id(0)
    obs = e.reset(seed=0)
    line = int(np.argmax(obs.rho))
    limits = np.asarray(e.get_thermal_limit(), dtype=np.float64).copy()
    original = limits[line]
    limits[line] = obs.a_or[line] / 1.3  # ~1.3 x its limit: overloaded, far below the hard threshold
    e.set_thermal_limit(limits)
    try:
        obs, *_ = e.step(e.action_space({}))  # the new limits take effect in the observation
        assert obs.rho[line] > 1.0 and obs.line_status[line]
        screen, do_nothing = agent.screen, e.action_space({})
        first = screen.score(obs, [do_nothing]).risk[0]
        settled = screen.score(obs, [do_nothing], persisted=True).risk[0]
        allowed = int(e.parameters.NB_TIMESTEP_OVERFLOW_ALLOWED) - int(obs.timestep_overflow[line])
        done, tripped_at = False, None
        for t in range(4 * (allowed + 1)):  # until the cascade settles: nothing over its limit, or game over
            obs, _, done, _ = e.step(do_nothing)
            tripped_at = t if tripped_at is None and (done or not obs.line_status[line]) else tripped_at
            if done or (tripped_at is not None and obs.rho.max() <= 1.0):
                break
        assert tripped_at == allowed, "grid2op's protections trip the line once its counter passes the allowed steps"
        assert first > 1.0  # the plain screen sees the overload of the next step
        if done:
            assert np.isinf(settled)
        else:
            assert np.isfinite(settled) and settled == pytest.approx(float(obs.rho.max()), abs=0.08)
    finally:
        limits[line] = original
        e.reset(seed=0)
        e.set_thermal_limit(limits)


class FakeScorer:
    """Scores every candidate at ``risk`` and gives look-ahead values from ``values`` (label -> value)."""

    def __init__(self, values):
        self.values = values

    def score(self, obs, candidates, due, **_):
        n = len(candidates)
        return Scored(np.full(n, 0.5), np.zeros(n), np.zeros(n)), n

    def look_ahead(self, obs, candidates, lines, **_):
        first = np.array([self.values[c.label] for c in candidates], dtype=np.float64)
        n = len(candidates)
        return (first, first, np.zeros((n, 0)), np.zeros((n, 0))), n


def no_harm_pipeline(values):
    settings = Settings.from_config(
        {"k": 1, "rho_threshold": 0.95, "revert_rho": 0.8, "maintenance_horizon": 12, "redispatch": False,
         "confirm": 1, "widen_rho": None, "loss_margin": 0.0, "revert_loss_margin": None,
         "loss_topology_gain": None, "shift_confirm": None, "lookahead_horizon": 12, "lookahead_k": 5,
         "lookahead_rho": 0.9}, 10)  # fmt: skip
    space = lambda d: "dn"  # noqa: E731
    return Pipeline(space, None, None, settings, FakeScorer(values), Evaluator(), Horizon(12, 3, None))


@pytest.mark.parametrize("found_value, kept", [(np.inf, True), (3.0, False)])
def test_do_no_harm_plays_an_action_only_when_its_look_ahead_is_no_worse(found_value, kept):
    """do-nothing's settled max rho 2.0 and the action's: inf (its cascade ends the game while do-nothing's does
    not) is kept back; a finite one (3.0 here) survives as do-nothing does: played."""
    pipeline = no_harm_pipeline({"do-nothing": 2.0, "table:1": found_value})
    obs = SimpleNamespace(rho=np.array([1.0]), line_status=np.array([True]))
    step = Step(obs, [], None, 1.0, np.nan, False)
    found = SearchResult("act", "table:1", 0.7, 3)
    chosen = pipeline._no_harm(step, found)
    assert (chosen is None) == kept and pipeline.n_kept == int(kept)


def test_a_work_budget_makes_decisions_independent_of_the_clock(monkeypatch):
    """With the work budget binding (simulate calls, screened rows) and time only the safety net, the same
    states give the same decisions on a clock ten times slower (a machine ten times slower)."""
    made = env(TRACK1)
    e = made  # the time limit only as the safety net, far above what the work limits let a step cost
    work = {"max_simulate_per_step": 4, "max_rows_per_step": 400, "lookahead_horizon": 12, "max_ms_per_step": 30000.0}

    def labels(slow):
        agent = load_agent(e.action_space, MODELS / TRACK1, work, parameters=e.parameters, threat=Threat.from_env(e))
        e.set_id(1)
        obs = e.reset(seed=0)
        agent.reset(obs)
        for _ in range(190):  # do-nothing up to the critical moment of this episode (max rho 0.95 at step 195)
            obs, *_ = e.step(e.action_space({}))
        if slow:
            real, start = time.perf_counter, time.perf_counter()
            monkeypatch.setattr(time, "perf_counter", lambda: start + 10.0 * (real() - start))
        chosen = []
        for _ in range(12):
            action = agent.act(obs, 0.0, False)
            record = agent.step_records[-1]
            chosen.append((agent.last_label, record["n_simulate"], record["n_screened"], record["budget_spent"]))
            obs, _, done, _ = e.step(action)
            if done:
                break
        monkeypatch.undo()
        return chosen, agent

    fast, agent = labels(False)
    slow, _ = labels(True)
    assert fast == slow
    assert any(spent for *_, spent in fast)  # the work budget bound
    assert isinstance(agent.evaluate.budget, Budget) and agent.evaluate.budget.max_rows == 400
