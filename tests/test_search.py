"""Risk and candidate filtering of the search, on hand-made simulate results (no grid needed)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from submission.search import (
    LOST_CONTINGENCY_RHO,
    STRESS_FAILURE_RISK,
    Budget,
    Candidate,
    Evaluator,
    Screened,
    confirm,
    maintenance_risk,
    risk,
    search,
    simulated_risk,
)


def sim_obs(rho):
    return SimpleNamespace(rho=np.asarray(rho, dtype=np.float32))


def ok_info(**kw):
    return {"is_illegal": False, "is_ambiguous": False, "exception": [], **kw}


class FakeObs:
    """``simulate`` answers from a table: action name -> (rho, done, info) or an exception to raise."""

    def __init__(self, outcomes):
        self.outcomes = outcomes
        self.calls = []

    def simulate(self, action):
        self.calls.append(action)
        out = self.outcomes[action]
        if isinstance(out, Exception):
            raise out
        rho, done, info = out
        return sim_obs(rho), 0.0, done, info


def test_risk_is_max_rho():
    assert risk(sim_obs([0.2, 0.91, 0.5])) == pytest.approx(0.91)


@pytest.mark.parametrize("rho", [[0.2, np.nan], [np.inf, 0.1], []])
def test_risk_of_nan_or_empty_is_infinite(rho):
    assert risk(sim_obs(rho)) == math.inf


@pytest.mark.parametrize(
    "outcome",
    [
        ([0.5], True, ok_info()),  # game over
        ([0.5], False, ok_info(is_illegal=True)),
        ([0.5], False, ok_info(is_ambiguous=True)),
        ([0.5], False, ok_info(exception=[RuntimeError("diverged")])),
        ([np.nan, 0.5], False, ok_info()),
        RuntimeError("backend crashed"),
    ],
    ids=["done", "illegal", "ambiguous", "exception", "nan", "raises"],
)
def test_bad_candidates_are_dropped(outcome):
    assert simulated_risk(FakeObs({"a": outcome}), "a") is None


def test_search_picks_minimum_risk_that_beats_do_nothing():
    obs = FakeObs(
        {
            "a": ([1.1], False, ok_info()),
            "b": ([0.7], False, ok_info(is_illegal=True)),  # lowest rho but illegal
            "c": ([0.9], False, ok_info()),
            "d": ([0.95], False, ok_info()),
        }
    )
    found = search(obs, [(x, x) for x in "abcd"], Evaluator(), baseline_risk=1.2)
    assert found.label == "c" and found.risk == pytest.approx(0.9) and found.n_candidates == 4


def test_search_returns_none_when_nothing_beats_do_nothing():
    obs = FakeObs({"a": ([1.3], False, ok_info()), "b": ([1.2], False, ok_info())})
    assert search(obs, [("a", "a"), ("b", "b")], Evaluator(), baseline_risk=1.2) is None


def test_search_when_do_nothing_fails_takes_any_valid_candidate():
    obs = FakeObs({"a": ([1.9], False, ok_info()), "b": RuntimeError("x")})
    found = search(obs, [("a", "a"), ("b", "b")], Evaluator(), baseline_risk=None)
    assert found.label == "a"


def test_evaluator_tracks_best_so_far_and_counts_calls():
    obs = FakeObs({"a": ([0.8], False, ok_info()), "b": ([0.6], False, ok_info()), "c": ([0.7], True, ok_info())})
    ev = Evaluator()
    for a in "abc":
        ev(obs, a)
    assert ev.best_action == "b" and ev.best_risk == pytest.approx(0.6) and ev.n_simulate == 3
    ev.start_step()
    assert ev.best_action is None and ev.n_simulate == 3


class StressObs(FakeObs):
    def simulate(self, action):
        if isinstance(action, tuple):  # action + stress
            return super().simulate(action[0] + "+stress")
        return super().simulate(action)


class Act(str):
    def __add__(self, other):
        return (str(self), other)


def test_stress_test_makes_a_topology_that_only_holds_with_the_line_lose():
    obs = StressObs(
        {
            "fragile": ([0.5], False, ok_info()),
            "fragile+stress": ([0.5], True, ok_info()),  # game over once the line is out
            "robust": ([0.8], False, ok_info()),
            "robust+stress": ([0.9], False, ok_info()),
        }
    )
    ev = Evaluator(stress="stress")
    assert ev(obs, Act("fragile")) == STRESS_FAILURE_RISK
    assert ev(obs, Act("robust")) == pytest.approx(0.9)
    found = search(obs, [("fragile", Act("fragile")), ("robust", Act("robust"))], ev, baseline_risk=None)
    assert found.label == "robust"


def test_stress_combination_that_is_illegal_falls_back_to_plain_risk():
    obs = StressObs({"reco": ([0.7], False, ok_info()), "reco+stress": ([0.1], False, ok_info(is_illegal=True))})
    assert Evaluator(stress="stress")(obs, Act("reco")) == pytest.approx(0.7)


def test_budget_of_calls_stops_the_search_and_keeps_the_best_so_far():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("abcd", [0.95, 0.6, 0.1, 0.05], strict=True)})
    ev = Evaluator(Budget(max_calls=2))
    ev.start_step()
    found = search(obs, [(x, x) for x in "abcd"], ev, baseline_risk=1.5)
    assert found.label == "b" and obs.calls == ["a", "b"] and ev.n_simulate == 2 and ev.exhausted
    ev.start_step()  # a new step has a new budget
    assert not ev.exhausted and ev(obs, "c") == pytest.approx(0.1)


def test_budget_of_time_stops_the_search():
    obs = FakeObs({x: ([0.5], False, ok_info()) for x in "ab"})
    ev = Evaluator(Budget(max_ms=1.0))
    ev.start_step()
    ev.budget.started -= 1.0  # a second has passed
    assert search(obs, [(x, x) for x in "ab"], ev, baseline_risk=1.5) is None and obs.calls == []


def test_episode_budget_is_shared_by_the_steps():
    obs = FakeObs({x: ([0.5], False, ok_info()) for x in "abc"})
    ev = Evaluator(Budget(calls_left_in_episode=3))
    for _ in range(2):
        ev.start_step()
        search(obs, [(x, x) for x in "ab"], ev, baseline_risk=1.5)
    assert obs.calls == ["a", "b", "a"] and ev.budget.calls_left_in_episode == 0


def test_a_raising_simulate_is_counted_with_its_traceback():
    obs = FakeObs({"a": RuntimeError("backend crashed"), "b": ([0.5], False, ok_info())})
    ev = Evaluator()
    assert ev(obs, "a") is None and ev(obs, "b") == pytest.approx(0.5)
    assert ev.n_errors == 1 and "backend crashed" in ev.first_error


# -- screen -> confirm ------------------------------------------------------------------------------------------
def test_maintenance_risk_is_the_worst_loss_and_a_split_counts_high():
    cont = np.array([[1.2, 0.9], [np.inf, 0.5]])
    assert maintenance_risk(cont) == pytest.approx([1.2, LOST_CONTINGENCY_RHO])
    assert maintenance_risk(np.zeros((2, 0))) == pytest.approx([0.0, 0.0])


def screened(risk, losses=None, maint=None):
    n = len(risk)
    return Screened(np.asarray(risk, float), np.asarray(losses or [0.0] * n, float), np.asarray(maint or [0.0] * n))


def test_confirm_simulates_the_best_screened_and_the_unmodelled_of_the_top_k():
    outcomes = {x: ([r], False, ok_info()) for x, r in zip("abcde", [0.9, 0.8, 0.7, 0.95, 0.6], strict=True)}
    obs = FakeObs(outcomes)
    cands = [Candidate(x, x) for x in "abcde"]
    # screened: a 0.91, b NaN (not modelled), c 0.69, d NaN beyond the top-2, e inf (game over)
    found = confirm(obs, cands, screened([0.91, np.nan, 0.69, np.nan, np.inf]), Evaluator(), 1.0, 2, 2)
    assert obs.calls == ["c", "a", "b"] and found.label == "c" and found.risk == pytest.approx(0.7)


def test_confirmed_risk_keeps_the_screened_maintenance_loss_and_must_beat_the_baseline():
    obs = FakeObs({"a": ([0.8], False, ok_info()), "b": ([0.85], False, ok_info())})
    cands = [Candidate("a", "a"), Candidate("b", "b")]
    found = confirm(obs, cands, screened([0.9, 0.85], maint=[0.9, 0.0]), Evaluator(), 1.5, 2, 0)
    assert found.label == "b" and found.risk == pytest.approx(0.85)
    assert confirm(obs, cands, screened([0.9, 0.85], maint=[0.9, 0.0]), Evaluator(), 0.85, 2, 0) is None


def test_loss_margin_prefers_lower_losses_among_near_best():
    obs = FakeObs({"a": ([0.80], False, ok_info()), "b": ([0.81], False, ok_info()), "c": ([0.9], False, ok_info())})
    cands = [Candidate(x, x) for x in "abc"]
    info = screened([0.80, 0.81, 0.9], losses=[30.0, 20.0, 10.0])
    assert confirm(obs, cands, info, Evaluator(), None, 3, 0, loss_margin=0.0).label == "a"
    assert confirm(obs, cands, info, Evaluator(), None, 3, 0, loss_margin=0.02).label == "b"


def test_a_screen_that_spent_the_time_still_gets_one_confirmation():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("ab", [0.7, 0.6], strict=True)})
    ev = Evaluator(Budget(max_ms=1.0))
    ev.start_step()
    ev.budget.started -= 1.0  # the screen took the whole budget
    found = confirm(obs, [Candidate("a", "a"), Candidate("b", "b")], screened([0.7, 0.6]), ev, 1.0, 2, 0)
    assert found.label == "b" and obs.calls == ["b"] and ev.exhausted
    assert ev(obs, "a", "a", overtime=True) is None and obs.calls == ["b"]  # once per step
    ev = Evaluator(Budget(max_calls=0, max_ms=1.0))  # the call limits are never exceeded
    ev.start_step()
    assert confirm(obs, [Candidate("a", "a")], screened([0.7]), ev, 1.0, 1, 0) is None


def test_confirm_does_not_simulate_what_the_screen_shows_losing_to_the_baseline():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("abc", [0.97, 1.2, 0.5], strict=True)})
    cands = [Candidate(x, x) for x in "abc"]
    # baseline 1.0: a (0.97) may win, b (1.2) cannot, c is not modelled and is among the first 3: simulated
    found = confirm(obs, cands, screened([0.97, 1.2, np.nan]), Evaluator(), 1.0, 3, 3)
    assert obs.calls == ["a", "c"] and found.label == "c"
    obs.calls.clear()
    assert confirm(obs, cands[:2], screened([1.2, 1.3]), Evaluator(), 1.0, 3, 0) is None and obs.calls == []
    # no baseline (do-nothing ends the game): every one of the best screened is simulated
    assert confirm(obs, cands[:2], screened([1.2, 1.3]), Evaluator(), None, 3, 0).label == "a"
    assert obs.calls == ["a", "b"]
