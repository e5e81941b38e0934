"""benchmarks/guard_oracle.py: the injections ahead it gives the guard, and the guard's losses at their worst."""

import numpy as np
import pytest
from helpers import SUBMISSION, env

from benchmarks.guard_oracle import give_oracle, injections_ahead, parse_args
from submission.loader import make_agent

TRACK1 = "l2rpn_neurips_2020_track1"


def test_the_oracle_reads_the_chronics_ahead_and_what_it_does_not_know_follows_the_load():
    e = env(TRACK1)
    obs = e.reset(seed=0, options={"time serie id": 1})
    data = e.chronics_handler.real_data.data
    t = int(data.current_index) + 12
    gen, load_p, load_q = injections_ahead(e, obs, 12, "all")
    assert (
        np.allclose(gen, data.prod_p[t]) and np.allclose(load_p, data.load_p[t]) and np.allclose(load_q, data.load_q[t])
    )
    dispatchable = np.asarray(obs.gen_redispatchable, dtype=bool)
    schedule = obs.gen_p - obs.actual_dispatch
    gen, load_p, _ = injections_ahead(e, obs, 12, "loads")
    assert np.allclose(load_p, data.load_p[t]) and np.allclose(gen[~dispatchable], schedule[~dispatchable])
    assert gen.sum() - schedule.sum() == pytest.approx(load_p.sum() - obs.load_p.sum(), rel=1e-4)
    gen, _, _ = injections_ahead(e, obs, 12, "renewables")
    assert np.allclose(gen[~dispatchable], data.prod_p[t][~dispatchable])
    gen, _, _ = injections_ahead(e, obs, 12, "schedules")
    assert np.allclose(gen[dispatchable], data.prod_p[t][dispatchable])
    assert np.allclose(gen[~dispatchable], schedule[~dispatchable])
    assert injections_ahead(e, obs, data.load_p.shape[0], "all") is None  # past the episode's end


def test_the_guard_with_the_oracle_prices_each_loss_at_its_worst_step():
    e = env(TRACK1)
    plain, oracle = make_agent(e, SUBMISSION), make_agent(e, SUBMISSION)
    give_oracle(oracle, e, [12, 36], "all")
    obs = e.reset(seed=0, options={"time serie id": 1})
    data = e.chronics_handler.real_data.data
    while data.load_p[int(data.current_index) + 36].sum() < 1.05 * obs.load_p.sum():  # to the morning's rise
        obs = e.step(e.action_space({}))[0]
    results = []
    for agent in (plain, oracle):
        agent.reset(obs)
        step = agent.pipeline.begin(obs)
        lines, odds = agent.watch.opponent.odds(obs)
        results.append(agent.pipeline._contingency_excess(step, [agent.do_nothing], lines, odds))
    (cont, excess, own, _), (worst, more, same, _) = results
    assert np.all(worst >= cont - 1e-9) and np.any(worst > cont + 1e-3)  # the morning's load ahead loads the losses
    assert more[0] >= excess[0] and np.array_equal(own, same)


@pytest.mark.parametrize("argv", [["--seeds", "1", "--ahead", "0"], ["--seeds", "nope"]])
def test_bad_arguments_are_refused(argv):
    with pytest.raises(SystemExit):
        parse_args(argv)
