"""The step's budget in work (simulate calls, screened rows): with it binding and the time limit only the safety
net, a step's decisions are a function of the observation alone, whatever the machine's speed."""

from contextlib import nullcontext

import pytest
from helpers import MODELS, env

from evaluation.cli import slowed_clock
from submission.config import validate_config
from submission.loader import load_agent, read_config
from submission.search import Budget

TRACK1 = "l2rpn_neurips_2020_track1"


def test_a_work_budget_makes_decisions_independent_of_the_clock():
    """The same states give the same decisions on a clock ten times slower (a machine ten times slower)."""
    e = env(TRACK1)  # the time limit only as the safety net, far above what the work limits let a step cost
    work = {"max_simulate_per_step": 4, "max_rows_per_step": 400, "max_ms_per_step": 30000.0}

    def labels(slow):
        agent = load_agent(e.action_space, MODELS / TRACK1, work, parameters=e.parameters)
        e.set_id(1)
        obs = e.reset(seed=0)
        agent.reset(obs)
        for _ in range(190):  # do-nothing up to the critical moment of this episode (max rho 0.95 at step 195)
            obs, *_ = e.step(e.action_space({}))
        chosen = []
        with slowed_clock(10.0) if slow else nullcontext():  # evaluate.py --slow-clock 10's clock
            for _ in range(12):
                action = agent.act(obs, 0.0, False)
                record = agent.step_records[-1]
                chosen.append((agent.last_label, record["n_simulate"], record["n_screened"], record["budget_spent"]))
                obs, _, done, _ = e.step(action)
                if done:
                    break
        return chosen, agent

    fast, agent = labels(False)
    slow, _ = labels(True)
    assert fast == slow
    assert any(spent for *_, spent in fast)  # the work budget bound
    assert isinstance(agent.evaluate.budget, Budget) and agent.evaluate.budget.max_rows == 400


@pytest.mark.parametrize("model", [TRACK1, "l2rpn_neurips_2020_track2"])
def test_the_shipped_competition_configs_are_bounded_in_work(model):
    """The competition models bound a step in work, with the time limit far above what that work costs here (the
    most of one step: ~1 s on this project's machine), so a ten times slower machine plays the same episodes
    (docs/lookahead.md, "A budget in work")."""
    config = validate_config(read_config(MODELS / model), model)
    assert config["max_rows_per_step"] is not None and config["max_simulate_per_step"] is not None
    assert config["max_ms_per_step"] >= 10_000.0
