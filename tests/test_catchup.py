"""Do-nothing's posture, the ledger of the agent's losses above it and the catch-up it gates (``catchup_rho``)."""

import numpy as np
import pytest
from grid2op.Parameters import Parameters
from helpers import MODELS, env

from submission.loader import load_agent
from submission.pipeline import OUTLOOK_DAY, OUTLOOK_STEPS, Step
from submission.rules import do_nothing_posture
from training.scenarios import make_env

CASE14 = "l2rpn_case14_sandbox"
#: quiet steps that play nothing: no threshold reached, no revert, no loss-lowering move is ever large enough
STILL = {"screen": True, "rho_threshold": 5.0, "revert_rho": 0.0, "loss_topology_gain": 1e5, "catchup_rho": 0.9}


def split(e, agent, seed=10004, after=3):
    """(the first observation, one ``after`` steps past the first table topology that keeps case14 up)."""
    e.set_id(0)
    first = e.reset(seed=seed)
    for action in agent.table:
        _, _, done, info = first.simulate(action)
        if not done and not info["is_illegal"] and (np.asarray(action.set_bus) == 2).any():
            break
    obs, _, done, _ = e.step(action)
    for _ in range(after - 1):
        obs, _, done, _ = e.step(e.action_space({}))
    assert not done and (obs.topo_vect == 2).any()
    return first, obs


def test_do_nothing_posture_moves_busbar_2_to_1_takes_the_lost_lines_out_and_screens_as_grid2op_plays_it():
    p = Parameters()
    p.MAX_SUB_CHANGED = p.MAX_LINE_STATUS_CHANGED = 99  # the posture changes many at once: legal here
    e = make_env(CASE14, param=p)
    agent = load_agent(e.action_space, MODELS / CASE14, STILL, parameters=e.parameters)
    first, obs = split(e, agent)
    none_lost = np.zeros(obs.n_line, dtype=bool)
    assert do_nothing_posture(first, e.action_space, none_lost) is None  # the reference topology, every line in
    lost = none_lost.copy()
    lost[int(np.flatnonzero(obs.line_status)[-1])] = True
    posture = do_nothing_posture(obs, e.action_space, lost)
    set_bus, status = np.asarray(posture.set_bus), np.asarray(posture.line_set_status)
    cls = type(e.action_space)
    ends = np.r_[cls.line_or_pos_topo_vect[lost], cls.line_ex_pos_topo_vect[lost]]
    assert np.array_equal(np.flatnonzero(status), np.flatnonzero(lost)) and (status[lost] == -1).all()
    moved = (obs.topo_vect == 2) & ~np.isin(np.arange(obs.dim_topo), ends)
    assert np.array_equal(set_bus == 1, moved) and not (set_bus[~moved]).any()
    screened = agent.screen.score(obs, [posture])
    simulated, _, done, info = obs.simulate(posture)
    assert bool(screened.supported[0]) and not done and not info["is_illegal"] and not info["is_ambiguous"]
    assert (simulated.topo_vect[simulated.topo_vect > 0] == 1).all() and not simulated.line_status[lost].any()
    assert float(screened.risk[0]) == pytest.approx(float(simulated.rho.max()), abs=1e-4)
    assert float(screened.losses[0]) == pytest.approx(float(simulated.gen_p.sum() - simulated.load_p.sum()), abs=1e-3)


def test_the_ledger_adds_the_losses_above_do_nothing_s_posture_at_the_marginal_cost_until_it_is_overloaded():
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, STILL, parameters=e.parameters)
    first, obs = split(e, agent)
    agent.reset(first)
    agent.act(first, 0.0, False)
    assert agent.pipeline.ledger == 0.0 and agent.step_records[-1]["label"] == "do-nothing"  # at the posture
    agent.act(obs, 0.0, False)
    posture = do_nothing_posture(obs, e.action_space, np.zeros(obs.n_line, dtype=bool))
    losses = agent.screen.score(obs, [e.action_space({}), posture]).losses
    price = float(np.max(type(obs).gen_cost_per_MW[obs.gen_p > 0]))
    assert losses[0] != pytest.approx(losses[1])  # the split costs (or saves) losses here
    assert agent.pipeline.ledger == pytest.approx((losses[0] - losses[1]) * price, rel=1e-9)
    assert not agent.pipeline.dn_overloaded and agent.pipeline.behind() == (losses[0] > losses[1])
    soft, hard, allowed = agent.screen.protections
    agent.screen.protections = (0.0, hard, allowed)  # every posture now counts as overloaded
    before = agent.pipeline.ledger
    for _ in range(allowed):
        agent.act(obs, 0.0, False)
    assert agent.pipeline.dn_overloaded and not agent.pipeline.behind()
    assert agent.pipeline.ledger == pytest.approx(before + (allowed - 1) * (losses[0] - losses[1]) * price)
    agent.act(obs, 0.0, False)  # no more entries once overloaded
    assert agent.pipeline.ledger == pytest.approx(before + (allowed - 1) * (losses[0] - losses[1]) * price)
    agent.reset(first)
    assert agent.pipeline.ledger == 0.0 and not agent.pipeline.dn_overloaded


@pytest.mark.parametrize("ledger, overloaded, caught_up", [(1.0, False, True), (0.0, False, False), (1.0, True, False)])
def test_a_quiet_step_catches_up_only_while_behind_and_do_nothing_s_posture_was_never_overloaded(
    ledger, overloaded, caught_up, monkeypatch
):
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, {**STILL, "revert_rho": 0.5}, parameters=e.parameters)
    e.set_id(0)
    obs = e.reset(seed=10004)
    agent.reset(obs)
    step = agent.pipeline.begin(obs)
    assert step.quiet and 0.5 <= step.risk < 0.9
    agent.pipeline.ledger, agent.pipeline.dn_overloaded = ledger, overloaded
    calls = []
    monkeypatch.setattr(
        agent.pipeline, "_lower_losses", lambda s, ceiling=None, floor=0.0: calls.append((ceiling, floor))
    )
    agent.pipeline.quiet_step(step)
    assert calls[0] == (step.risk, 0.0)  # the loaded step's own move first, under do-nothing's max rho
    assert calls[1:] == ([(0.9, 0.9)] if caught_up else [])
    agent.pipeline.quiet_step(Step(**{**vars(step), "risk": 0.95}))  # do-nothing above catchup_rho: nothing to add
    assert calls[-1] == (0.95, 0.0)


def test_holds_ahead_with_a_floor_lets_a_move_load_the_outlook_up_to_it():
    e = env(CASE14)
    e.set_id(0)
    history = [e.reset(seed=10004)]
    for _ in range(OUTLOOK_DAY):
        history.append(e.step(e.action_space({}))[0])
    agent = load_agent(e.action_space, MODELS / CASE14, {**STILL, "revert_rho": 0.5}, parameters=e.parameters)
    now = history[OUTLOOK_DAY]
    agent.reset(history[0])
    for t, o in enumerate(history):
        agent.pipeline.history[t] = (o.gen_p - o.actual_dispatch, o.load_p, o.load_q)
    step = agent.pipeline.begin(now)
    outlook = agent.pipeline.outlook(now)
    candidates = agent.pipeline._table_candidates(now, np.arange(len(agent.table)))
    rows = [
        agent.screen.score(now, [e.action_space({})] + [c.action for c in candidates], injections=i) for i in outlook
    ]
    risk = np.array([r.risk for r in rows])
    losses = np.array([r.losses for r in rows]).sum(axis=0)
    lower = np.isfinite(losses[1:]) & (losses[1:] < losses[0]) & np.isfinite(risk[:, 1:]).all(axis=0)
    higher = lower & (risk[:, 1:] > risk[:, :1] + 1e-3).any(axis=0)  # lower losses, a higher max rho somewhere
    assert higher.any() and len(OUTLOOK_STEPS) == len(rows)
    floor = float(risk[:, 1:][:, higher].max()) + 0.01
    plain = agent.pipeline._holds_ahead(step, candidates)
    floored = agent.pipeline._holds_ahead(step, candidates, floor)
    assert not plain[higher].any() and floored[higher].all()
    assert np.array_equal(floored, lower & (risk[:, 1:] <= np.maximum(risk[:, :1], floor) + 1e-3).all(axis=0))
