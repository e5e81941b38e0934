"""The two-step sequences of table topologies (config ``pair_rho``, submission/pipeline.py ``Pipeline._pairs``)."""

import numpy as np
from helpers import MODELS, env

from submission.loader import load_agent
from submission.pipeline import PAIR_FIRSTS, PAIR_SECONDS
from submission.rules import table_rows
from submission.search import SearchResult
from submission.threat import Opponent

TRACK1 = "l2rpn_neurips_2020_track1"


def stressed(**config):
    """The track-1 agent on an attacked february step (seed 35, step 136 of do-nothing: max rho above 2)."""
    e = env(TRACK1)
    agent = load_agent(e.action_space, MODELS / TRACK1, config, parameters=e.parameters, opponent=Opponent.from_env(e))
    obs = e.reset(seed=35, options={"time serie id": 1})
    agent.reset(obs)
    while obs.current_step < 136:
        obs, _, done, _ = e.step(e.action_space())
    return agent, obs


def test_the_first_of_the_best_pair_is_played_and_trips_nothing():
    agent, obs = stressed(pair_rho=3.0)  # max rho 2.4 here: any pair the screen models qualifies, the best is played
    pipeline, screen, table = agent.pipeline, agent.screen, agent.table
    step = pipeline.begin(obs)
    unclear = SearchResult(agent.do_nothing, "table:0", 3.0, 1)  # as if one step's best left max rho at 3.0
    found = pipeline._pairs(step, unclear)
    assert found is not None and found.label.startswith("pair:")
    first, second = (int(x) for x in found.label.split(":")[1].split(">"))
    assert found.action is table[first] and table.sub_ids[first] != table.sub_ids[second]
    # the pair is the best of those the stage builds: the best singles that trip nothing, then the best seconds
    rows = [i for i, a in table_rows(obs, table, np.arange(len(table)), agent.action_space) if a is table[i]]
    alone = screen.score(obs, [table[i] for i in rows], rows, next_dispatch=step.next_dispatch)
    value = np.where(np.isfinite(alone.risk), alone.risk, np.inf)
    order = np.argsort(value, kind="stable")
    safe = np.isfinite(value) & ~alone.tripped.any(axis=1)
    assert safe[rows.index(first)] and list(order).index(rows.index(first)) < PAIR_FIRSTS
    assert list(order).index(rows.index(second)) < PAIR_SECONDS
    pairs = [(rows[a], rows[b]) for a in order[:PAIR_FIRSTS] if safe[a] for b in order[:PAIR_SECONDS]
             if np.isfinite(value[b]) and table.sub_ids[rows[a]] != table.sub_ids[rows[b]]]  # fmt: skip
    both = screen.score_pairs(obs, [a for a, _ in pairs], [b for _, b in pairs], step.next_dispatch)
    assert pairs[int(np.nanargmin(np.where(np.isfinite(both.risk), both.risk, np.nan)))] == (first, second)
    sim_obs, _, done, _ = obs.simulate(table[first])
    kept = np.asarray(obs.line_status) & (np.asarray(obs.time_next_maintenance) != 1)
    assert not done and np.all(np.asarray(sim_obs.line_status)[kept])
    # the step after is the second's: no sequence opens there
    pipeline.paired_step = int(obs.current_step) - 1
    assert pipeline._pairs(step, unclear) is None


def test_no_pair_where_one_step_clears_none_below_or_the_key_is_off():
    agent, obs = stressed(pair_rho=3.0)
    step = agent.pipeline.begin(obs)
    assert agent.pipeline._pairs(step, None) is None  # do-nothing's 2.44 is already below pair_rho
    cleared = SearchResult(agent.do_nothing, "table:0", 2.99, 1)
    assert agent.pipeline._pairs(step, cleared) is None  # and so is this best of one step
    agent, obs = stressed(pair_rho=0.5)  # no pair gets this stressed grid below 0.5
    assert agent.pipeline._pairs(agent.pipeline.begin(obs), None) is None
    agent, obs = stressed()  # the shipped config
    assert agent.pipeline.settings.pair_rho is None
