"""The opponent read from the environment, the attack watch, and the guard that prepares for the attack to come."""

import logging
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import MODELS, env

from submission.loader import load_agent
from submission.pipeline import GUARD_BAND, REMEDY_STEPS
from submission.policy import top_k
from submission.redispatch import shifts as redispatch_shifts
from submission.search import SearchResult
from submission.threat import Opponent, Watch

TRACK1 = "l2rpn_neurips_2020_track1"


def test_opponent_is_read_from_the_environment():
    e = env(TRACK1)
    opponent = Opponent.from_env(e)
    kwargs = e._kwargs_opponent
    assert [e.name_line[i] for i in opponent.lines] == kwargs["lines_attacked"]
    assert opponent.normalization.tolist() == kwargs["rho_normalization"]
    assert (opponent.period, opponent.duration) == (288, 48)
    assert Opponent.from_env(env("l2rpn_case14_sandbox")) is None  # no opponent there
    assert Opponent.from_env(env("l2rpn_neurips_2020_track2")) is None  # an opponent that never attacks


def test_opponent_naming_a_line_the_grid_lacks_is_refused():
    e = env(TRACK1)
    fake = SimpleNamespace(
        _opponent_class=type(e._opponent), _kwargs_opponent={**e._kwargs_opponent, "lines_attacked": ["nope"]},
        _opponent_init_budget=1.0, _opponent_attack_duration=48, name_line=e.name_line,
    )  # fmt: skip
    with pytest.raises(ValueError, match="nope"):
        Opponent.from_env(fake)


def test_odds_follow_rho_over_normalisation_among_connected_lines():
    opponent = Opponent(np.array([0, 2, 3]), np.array([0.5, 1.0, 0.25]), 10, 4)
    obs = SimpleNamespace(rho=np.array([0.5, 9.0, 0.5, 0.5]), line_status=np.array([True, True, True, False]))
    lines, odds = opponent.odds(obs)
    assert lines.tolist() == [0, 2] and np.allclose(odds, [2 / 3, 1 / 3])


def observation(status, cooldown=0, maintenance=-1):
    n = len(status)
    return SimpleNamespace(
        line_status=np.array(status, dtype=bool),
        time_before_cooldown_line=np.full(n, cooldown),
        time_next_maintenance=np.full(n, maintenance),
    )


def test_watch_sees_one_attack_per_window():
    watch = Watch(Opponent(np.array([0, 1]), np.ones(2), 10, 4))
    assert not watch.pending  # before the first observation
    for _ in range(3):
        watch.update(observation([True, True, True]))
    assert watch.pending
    watch.update(observation([True, False, True], cooldown=4))  # the opponent's line out for its duration
    assert not watch.pending
    for _ in range(6):  # steps 4..9: the same window
        watch.update(observation([True, False, True], cooldown=2))
        assert not watch.pending
    watch.update(observation([True, True, True]))  # step 10: a new window
    assert watch.pending
    watch.reset()
    watch.update(observation([True, True, True]))
    assert watch.pending


@pytest.mark.parametrize(
    "why",
    [
        dict(status=[True, False, True], cooldown=2),  # a protection trip's or the agent's own cooldown
        dict(status=[True, False, True], cooldown=4, maintenance=0),  # maintenance
        dict(status=[True, True, False], cooldown=4),  # a line the opponent does not attack
    ],
)
def test_watch_ignores_lines_lost_otherwise(why):
    watch = Watch(Opponent(np.array([0, 1]), np.ones(2), 10, 4))
    watch.update(observation([True, True, True]))
    watch.update(observation(**why))
    assert watch.pending


def test_watch_finds_the_attacks_of_a_track1_episode():
    e = env(TRACK1)
    watch = Watch(Opponent.from_env(e))
    watch.update(e.reset(seed=0, options={"time serie id": 0}))
    pending, first = [], None
    for step in range(1, 300):
        obs, _, done, info = e.step(e.action_space({}))
        if done:
            break
        watch.update(obs)
        pending.append(watch.pending)
        attacked = info.get("opponent_attack_line")
        if first is None and attacked is not None and np.any(attacked):
            first = step
    assert first is not None, "no attack in the first window"
    # pending[i] is said at step i + 1: until the attack, then not until the next window (step 288)
    assert all(pending[: first - 1]) and pending[first - 1 :] and not any(pending[first - 1 : 287])
    assert all(pending[287:])


def guarded_agent(**config):
    """The track-1 agent with the plain guard (no per-line remedy limit unless asked), on february's first step."""
    e = env(TRACK1)
    agent = load_agent(
        e.action_space, MODELS / TRACK1, {"guard_limit": 1.0, "guard_remedy": None, **config},
        parameters=e.parameters, opponent=Opponent.from_env(e),
    )  # fmt: skip
    obs = e.reset(seed=0, options={"time serie id": 1})  # february: losing the corridor puts max rho near 2
    agent.reset(obs)
    return agent, obs


def test_guard_shifts_generation_away_from_the_likely_attack():
    agent, obs = guarded_agent(guard_rho=0.95)  # max rho is 0.918 at this first step
    step = agent.pipeline.begin(obs)
    assert step.quiet
    lines, odds = agent.watch.opponent.odds(obs)
    before = agent.pipeline._contingency_excess(step, [agent.do_nothing], lines, odds)
    found = agent.pipeline._guard(step)
    assert found is not None and found.label.startswith("guard+shift:")
    assert found.risk < 0.95
    after = agent.pipeline._contingency_excess(step, [found.action], lines, odds)
    assert after[1][0] < before[1][0] - 0.001  # the odds-weighted excess over the limit falls
    assert np.all(after[0][0] <= np.maximum(before[0][0], 1.0) + 1e-3)  # and no line's loss gets worse above it
    assert agent._decide(obs)[1] == found.label


def test_a_loss_no_topology_absorbs_gets_a_lower_limit():
    agent, obs = guarded_agent(guard_limit=1.4, guard_remedy=1.05)
    pipeline, step = agent.pipeline, agent.pipeline.begin(obs)
    lines, odds = agent.watch.opponent.odds(obs)
    losses = pipeline._contingency_excess(step, [agent.do_nothing], lines, odds)[0][0]
    rows = pipeline.n_screened
    limits = pipeline._limits(step, lines, losses)
    assert pipeline.n_screened > rows and np.all((limits >= 1.05) & (limits <= 1.4))
    # the corridor's loss (2.13 here) against the best of the policy's top-K topologies played with it
    corridor = int(np.argmax(losses))
    table = pipeline._table_candidates(obs, top_k(agent.policy.scores(obs), agent.settings.k))
    result = agent.screen.score(
        obs, [c.action for c in table], [c.table_index for c in table], [int(lines[corridor])],
        next_dispatch=step.next_dispatch, approximate_redispatch=True,
    )  # fmt: skip
    remedied = np.min(np.where(np.isfinite(result.risk), result.contingency_risk[:, 0], np.inf))
    assert losses[corridor] - remedied > 0.1  # topologies absorb part of it, not all
    assert limits[corridor] == pytest.approx(min(1.4, 1.05 + losses[corridor] - remedied))
    far = losses <= 1.05 - GUARD_BAND  # losses too light to matter keep guard_limit
    assert far.any() and np.all(limits[far] == 1.4)
    # kept for REMEDY_STEPS steps on the same topology, then measured again
    rows = pipeline.n_screened
    assert np.array_equal(pipeline._limits(step, lines, losses), limits) and pipeline.n_screened == rows
    agent.watch.step += REMEDY_STEPS
    pipeline._limits(step, lines, losses)
    assert pipeline.n_screened > rows


def test_guard_limits_without_guard_remedy_are_guard_limit():
    agent, obs = guarded_agent(guard_limit=1.4)
    step = agent.pipeline.begin(obs)
    lines, _ = agent.watch.opponent.odds(obs)
    rows = agent.pipeline.n_screened
    assert np.all(agent.pipeline._limits(step, lines, np.full(lines.size, 2.0)) == 1.4)
    assert agent.pipeline.n_screened == rows


def test_guard_keeps_the_grid_below_guard_rho():
    agent, obs = guarded_agent()  # 0.9: no shift brings this first step's 0.918 below it
    assert agent.pipeline._guard(agent.pipeline.begin(obs)) is None


def test_no_guard_once_the_windows_attack_has_come():
    agent, obs = guarded_agent(guard_rho=0.95)  # a shift qualifies here while the attack is to come (above)
    step = agent.pipeline.begin(obs)
    assert agent.pipeline._guard(step) is not None
    agent.watch.attacked_window = 0
    assert agent.pipeline._guard(step) is None


def test_guard_off_by_default():
    e = env(TRACK1)
    agent = load_agent(e.action_space, MODELS / TRACK1, parameters=e.parameters, opponent=Opponent.from_env(e))
    obs = e.reset(seed=0, options={"time serie id": 1})
    agent.reset(obs)
    assert not agent._decide(obs)[1].startswith("guard")


def test_a_guard_without_an_opponent_says_it_stays_off(caplog):
    e = env(TRACK1)
    with caplog.at_level(logging.WARNING, logger="submission.loader"):
        agent = load_agent(e.action_space, MODELS / TRACK1, parameters=e.parameters)  # shipped: guard_limit 1.4
    assert agent.watch is None and "guard stays off" in caplog.text


def test_row_odds_are_the_opponents_draw_on_each_rows_flows():
    e = env(TRACK1)
    opponent = Opponent.from_env(e)
    obs = e.reset(seed=0, options={"time serie id": 1})
    lines, odds = opponent.odds(obs)
    rho = np.asarray(obs.rho, dtype=np.float64)
    got = opponent.row_odds(np.vstack([rho, 2 * rho, np.full(rho.size, np.nan)]), lines)
    assert np.allclose(got[0], odds) and np.allclose(got[1], odds) and np.all(got[2] == 0)
    unloaded = rho.copy()
    unloaded[lines[0]] /= 2  # unloading one attack line moves its share of the draw onto the others
    moved = opponent.row_odds(unloaded, lines)[0]
    assert moved[0] < odds[0] and np.all(moved[1:] > odds[1:]) and moved.sum() == pytest.approx(1.0)


def test_guard_remedy_weighs_each_shift_by_the_odds_of_its_own_flows():
    agent, obs = guarded_agent(guard_limit=1.4, guard_remedy=1.05)
    pipeline, step = agent.pipeline, agent.pipeline.begin(obs)
    lines, odds = agent.watch.opponent.odds(obs)
    base = SearchResult(agent.do_nothing, "guard", np.inf, 0)
    shifts = [action for _, action, _ in redispatch_shifts(obs, agent.action_space, base)]
    every = np.ones(lines.size, dtype=bool)
    cont, excess, own, weights = pipeline._contingency_excess(step, shifts, lines, odds, odds_of=(lines, every))
    modelled = np.isfinite(own)
    assert modelled.sum() > 10 and np.allclose(weights[modelled].sum(axis=1), 1.0)
    assert np.abs(weights[modelled] - odds).max() > 1e-3  # the shifts move the draw
    assert np.allclose(excess[modelled], (np.clip(cont - 1.4, 0, None) * weights)[modelled].sum(axis=1))
    fixed = pipeline._contingency_excess(step, shifts, lines, odds)  # without odds_of: today's odds for every row
    assert np.allclose(fixed[3], odds)
