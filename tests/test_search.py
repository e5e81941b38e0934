"""Simulation, budget and the one picker (``confirm``), on hand-made simulate results (no grid needed)."""

from types import SimpleNamespace

import numpy as np
import pytest

from submission.risk import GAME_OVER_CONTINGENCY
from submission.scorer import Candidate, NullScorer, Scored
from submission.search import Budget, Evaluator, confirm, simulated_risk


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


def simulate_all(obs, names, ev, baseline):
    """What the agent does with the NullScorer: every candidate simulated in order, the best that beats the
    baseline picked (the paper's search)."""
    cands = [Candidate(x, x) for x in names]
    scored, _ = NullScorer().score(obs, cands, [])
    return confirm(obs, cands, scored, ev, baseline, 0, len(cands)).best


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


def test_the_null_scorer_simulates_everything_and_picks_the_minimum_risk_that_beats_do_nothing():
    obs = FakeObs(
        {
            "a": ([1.1], False, ok_info()),
            "b": ([0.7], False, ok_info(is_illegal=True)),  # lowest rho but illegal
            "c": ([0.9], False, ok_info()),
            "d": ([0.95], False, ok_info()),
        }
    )
    found = simulate_all(obs, "abcd", Evaluator(), 1.2)
    assert found.label == "c" and found.risk == pytest.approx(0.9) and found.n_candidates == 4
    assert obs.calls == list("abcd")


def test_nothing_is_picked_when_nothing_beats_do_nothing():
    obs = FakeObs({"a": ([1.3], False, ok_info()), "b": ([1.2], False, ok_info())})
    assert simulate_all(obs, "ab", Evaluator(), 1.2) is None


def test_when_do_nothing_fails_any_valid_candidate_wins():
    obs = FakeObs({"a": ([1.9], False, ok_info()), "b": RuntimeError("x")})
    found = simulate_all(obs, "ab", Evaluator(), None)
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
    ev = Evaluator(stress=(("stress",),))
    assert ev(obs, Act("fragile")) == GAME_OVER_CONTINGENCY
    assert ev(obs, Act("robust")) == pytest.approx(0.9)
    cands = [Candidate("fragile", Act("fragile")), Candidate("robust", Act("robust"))]
    found = confirm(obs, cands, Scored.unknown(2), ev, None, 0, 2).best
    assert found.label == "robust"
    # a maintenance risk the scorer modelled is used as it is: no stress simulation
    obs.calls.clear()
    assert ev(obs, Act("fragile"), maintenance=0.6) == pytest.approx(0.6) and obs.calls == ["fragile"]


def test_stress_combination_that_is_illegal_falls_back_to_plain_risk():
    obs = StressObs({"reco": ([0.7], False, ok_info()), "reco+stress": ([0.1], False, ok_info(is_illegal=True))})
    assert Evaluator(stress=(("stress",),))(obs, Act("reco")) == pytest.approx(0.7)


class PerLineObs(FakeObs):
    """``simulate`` of ``action + stress`` answers ``<action>+<stress>``."""

    def simulate(self, action):
        return super().simulate(f"{action[0]}+{action[1]}" if isinstance(action, tuple) else action)


def test_each_outage_is_a_stress_of_its_own_and_the_worst_counts():
    """Two lines due at different steps: each outage is lost on its own, the worst counting; an illegal
    combination is left out."""
    obs = PerLineObs({
        "topo": ([0.6], False, ok_info()), "topo+l1": ([0.7], False, ok_info()), "topo+l2": ([0.9], False, ok_info()),
        "reco": ([0.5], False, ok_info()), "reco+l1": ([0.8], False, ok_info()),
        "reco+l2": ([0.1], False, ok_info(is_illegal=True)),
    })  # fmt: skip
    ev = Evaluator(stress=(("l1",), ("l2",)))
    assert ev(obs, Act("topo")) == pytest.approx(0.9)
    assert ev(obs, Act("reco")) == pytest.approx(0.8)
    assert obs.calls == ["topo", "topo+l1", "topo+l2", "reco", "reco+l1", "reco+l2"]


def test_an_outage_of_two_lines_is_simulated_whole_and_else_line_by_line():
    """Two lines leaving on the same step are one outage: simulated in one action where that is legal (its lines
    alone are then not simulated), else (one line status change a step) each line alone, the worst counting."""
    obs = PerLineObs({
        "topo": ([0.6], False, ok_info()), "topo+both": ([1.3], False, ok_info()),
        "reco": ([0.5], False, ok_info()), "reco+both": ([0.1], False, ok_info(is_illegal=True)),
        "reco+l1": ([0.8], False, ok_info()), "reco+l2": ([0.7], True, ok_info()),
    })  # fmt: skip
    ev = Evaluator(stress=(("both", "l1", "l2"),))
    assert ev(obs, Act("topo")) == pytest.approx(1.3)
    assert ev(obs, Act("reco")) == GAME_OVER_CONTINGENCY  # l2 alone ends the game
    assert obs.calls == ["topo", "topo+both", "reco", "reco+both", "reco+l1", "reco+l2"]


def test_budget_of_calls_stops_the_search_and_keeps_the_best_so_far():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("abcd", [0.95, 0.6, 0.1, 0.05], strict=True)})
    ev = Evaluator(Budget(max_calls=2))
    ev.start_step()
    found = simulate_all(obs, "abcd", ev, 1.5)
    assert found.label == "b" and obs.calls == ["a", "b"] and ev.n_simulate == 2 and ev.exhausted
    ev.start_step()  # a new step has a new budget
    assert not ev.exhausted and ev(obs, "c") == pytest.approx(0.1)


def test_budget_of_time_stops_the_search():
    obs = FakeObs({x: ([0.5], False, ok_info()) for x in "ab"})
    ev = Evaluator(Budget(max_ms=1.0))
    ev.start_step()
    ev.budget.started -= 1.0  # a second has passed
    found = simulate_all(obs, "ab", ev, 1.5)  # one overtime confirmation, then nothing
    assert found.label == "a" and obs.calls == ["a"] and ev.exhausted


def test_episode_budget_is_shared_by_the_steps():
    obs = FakeObs({x: ([0.5], False, ok_info()) for x in "abc"})
    ev = Evaluator(Budget(calls_left_in_episode=3))
    for _ in range(2):
        ev.start_step()
        simulate_all(obs, "ab", ev, 1.5)
    assert obs.calls == ["a", "b", "a"] and ev.budget.calls_left_in_episode == 0


def test_a_raising_simulate_is_counted_with_its_traceback():
    obs = FakeObs({"a": RuntimeError("backend crashed"), "b": ([0.5], False, ok_info())})
    ev = Evaluator()
    assert ev(obs, "a") is None and ev(obs, "b") == pytest.approx(0.5)
    assert ev.n_errors == 1 and "backend crashed" in ev.first_error


# -- scored -> confirm ------------------------------------------------------------------------------------------
def screened(risk, losses=None, maint=None):
    n = len(risk)
    return Scored(np.asarray(risk, float), np.asarray(losses or [0.0] * n, float), np.asarray(maint or [0.0] * n))


def test_confirm_simulates_the_best_screened_and_the_unmodelled_of_the_top_k():
    outcomes = {x: ([r], False, ok_info()) for x, r in zip("abcde", [0.9, 0.8, 0.7, 0.95, 0.6], strict=True)}
    obs = FakeObs(outcomes)
    cands = [Candidate(x, x) for x in "abcde"]
    # screened: a 0.91, b NaN (not modelled), c 0.69, d NaN beyond the top-2, e inf (game over)
    found = confirm(obs, cands, screened([0.91, np.nan, 0.69, np.nan, np.inf]), Evaluator(), 1.0, 2, 2).best
    assert obs.calls == ["c", "a", "b"] and found.label == "c" and found.risk == pytest.approx(0.7)


def test_confirmed_risk_keeps_the_screened_maintenance_loss_and_must_beat_the_baseline():
    obs = FakeObs({"a": ([0.8], False, ok_info()), "b": ([0.85], False, ok_info())})
    cands = [Candidate("a", "a"), Candidate("b", "b")]
    found = confirm(obs, cands, screened([0.9, 0.85], maint=[0.9, 0.0]), Evaluator(), 1.5, 2, 0).best
    assert found.label == "b" and found.risk == pytest.approx(0.85)
    assert confirm(obs, cands, screened([0.9, 0.85], maint=[0.9, 0.0]), Evaluator(), 0.85, 2, 0).best is None


def test_loss_margin_prefers_lower_losses_among_near_best():
    obs = FakeObs({"a": ([0.80], False, ok_info()), "b": ([0.81], False, ok_info()), "c": ([0.9], False, ok_info())})
    cands = [Candidate(x, x) for x in "abc"]
    info = screened([0.80, 0.81, 0.9], losses=[30.0, 20.0, 10.0])
    assert confirm(obs, cands, info, Evaluator(), None, 3, 0, loss_margin=0.0).best.label == "a"
    assert confirm(obs, cands, info, Evaluator(), None, 3, 0, loss_margin=0.02).best.label == "b"


def test_a_screen_that_spent_the_time_still_gets_one_confirmation():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("ab", [0.7, 0.6], strict=True)})
    ev = Evaluator(Budget(max_ms=1.0))
    ev.start_step()
    ev.budget.started -= 1.0  # the screen took the whole budget
    found = confirm(obs, [Candidate("a", "a"), Candidate("b", "b")], screened([0.7, 0.6]), ev, 1.0, 2, 0).best
    assert found.label == "b" and obs.calls == ["b"] and ev.exhausted
    assert ev(obs, "a", "a", overtime=True) is None and obs.calls == ["b"]  # once per step
    ev = Evaluator(Budget(max_calls=0, max_ms=1.0))  # the call limits are never exceeded
    ev.start_step()
    assert confirm(obs, [Candidate("a", "a")], screened([0.7]), ev, 1.0, 1, 0).best is None


def test_confirm_does_not_simulate_what_the_screen_shows_losing_to_the_baseline():
    obs = FakeObs({x: ([r], False, ok_info()) for x, r in zip("abc", [0.97, 1.2, 0.5], strict=True)})
    cands = [Candidate(x, x) for x in "abc"]
    # baseline 1.0: a (0.97) may win, b (1.2) cannot, c is not modelled and is among the first 3: simulated
    found = confirm(obs, cands, screened([0.97, 1.2, np.nan]), Evaluator(), 1.0, 3, 3).best
    assert obs.calls == ["a", "c"] and found.label == "c"
    obs.calls.clear()
    assert confirm(obs, cands[:2], screened([1.2, 1.3]), Evaluator(), 1.0, 3, 0).best is None and obs.calls == []
    # no baseline (do-nothing ends the game): every one of the best screened is simulated
    assert confirm(obs, cands[:2], screened([1.2, 1.3]), Evaluator(), None, 3, 0).best.label == "a"
    assert obs.calls == ["a", "b"]


# -- the two bugs of issue 22 ------------------------------------------------------------------------------------
def test_the_baseline_filter_comes_before_the_loss_tie_break():
    """Confirmed risks 0.90 and 0.915 (the second with lower screened losses), baseline 0.91, margin 0.02: 0.90
    beats the baseline and wins (the old picker took the lower-loss 0.915, then lost it to the baseline)."""
    obs = FakeObs({"a": ([0.90], False, ok_info()), "b": ([0.915], False, ok_info())})
    cands = [Candidate("a", "a"), Candidate("b", "b")]
    info = screened([0.90, 0.915], losses=[30.0, 20.0])
    found = confirm(obs, cands, info, Evaluator(), 0.91, 2, 0, loss_margin=0.02).best
    assert found is not None and found.label == "a" and found.risk == pytest.approx(0.90)


class StressedFake(FakeObs):
    """``simulate`` of ``action + stress`` (the lines due for maintenance out) answers ``<action>+stress``."""

    def simulate(self, action):
        return super().simulate(f"{action[0]}+stress" if isinstance(action, tuple) else action)


def test_an_unmodelled_row_is_judged_by_its_simulation_and_the_stress_test():
    """A line is due for maintenance and the scorer could not model a candidate (a reconnection with an unknown
    bus, a shift under a running dispatch): its maintenance risk is simulate's stress test, not a made-up 3.0 that
    could never win."""
    obs = StressedFake({"reco": ([0.70], False, ok_info()), "reco+stress": ([0.80], False, ok_info()),
                        "topo": ([0.85], False, ok_info())})  # fmt: skip
    cands = [Candidate("reco", Act("reco")), Candidate("topo", Act("topo"))]
    info = Scored(np.array([np.nan, 0.9]), np.array([np.nan, 10.0]), np.array([np.nan, 0.9]))  # topo: modelled
    ev = Evaluator(stress=(("stress",),))
    found = confirm(obs, cands, info, ev, 0.95, 3, 1).best
    assert found is not None and found.label == "reco" and found.risk == pytest.approx(0.80)
    assert obs.calls == ["topo", "reco", "reco+stress"]  # the modelled row needs no stress simulation


def test_two_lines_due_together_on_track1_are_one_outage_stressed_one_at_a_time():
    """Two lines whose maintenance starts on the same step are one outage (the screen loses them together). Track 1
    allows one line status change a step, so disconnecting both in one action is illegal (the stress test used to
    say nothing then): each alone is legal, and the worst of the two counts."""
    from helpers import env

    from submission.rules import due_lines, maintenance_stress

    e = env("l2rpn_neurips_2020_track1")
    obs = e.reset(seed=0, options={"time serie id": 0})
    lines = np.argsort(-obs.rho)[:2]  # the two most loaded lines, both connected
    obs.time_next_maintenance[:] = -1
    obs.time_next_maintenance[lines] = 5
    obs.duration_next_maintenance[lines] = 12
    assert due_lines(obs, 12) == [tuple(sorted(int(x) for x in lines))] and due_lines(obs, 0) == []
    stress = maintenance_stress(e.action_space, due_lines(obs, 12))
    assert len(stress) == 1 and len(stress[0]) == 3  # the outage whole, then its lines alone
    assert obs.simulate(stress[0][0])[3]["is_illegal"]
    ev, alone = Evaluator(stress=stress), []
    for one in stress[0][1:]:
        sim, _, done, info = obs.simulate(one)
        assert not info["is_illegal"]
        alone.append(GAME_OVER_CONTINGENCY if done else float(sim.rho.max()))
    assert ev.stress_test(obs, e.action_space({})) == pytest.approx(max(alone))


def test_due_lines_are_the_outages_maintenance_brings():
    """One outage per step on which a connected line's maintenance starts: the lines starting then, and those
    started earlier and still in maintenance; a line already out or beyond the horizon is not in any."""
    from types import SimpleNamespace

    from submission.rules import due_lines

    obs = SimpleNamespace(
        time_next_maintenance=np.array([3, 3, 5, 9, -1, 2, 40]),
        duration_next_maintenance=np.array([4, 12, 1, 2, 0, 12, 3]),
        line_status=np.array([True, True, True, True, True, False, True]),
    )
    # line 0 runs 3-6, line 1 3-14, line 2 at 5, line 3 9-10; line 5 is out already, line 6 beyond the horizon
    assert due_lines(obs, 12) == [(0, 1), (0, 1, 2), (1, 3)]
    assert due_lines(obs, 4) == [(0, 1)]
    assert due_lines(obs, 0) == []
