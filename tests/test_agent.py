"""The SAS agent on real bundled grids: legal actions, fallbacks, determinism, the safety rules."""

from types import SimpleNamespace

import numpy as np
import pytest
from helpers import MODELS, SUBMISSION, env

from submission import make_agent
from submission.loader import load_agent
from submission.redispatch import endangered as redispatch_endangered
from submission.redispatch import shifts as redispatch_shifts
from submission.redispatch import unwind as redispatch_unwind
from submission.redispatch import unwind_change
from submission.rules import prefilter, reverts, table_candidates
from submission.screen import Screen

CASE14 = "l2rpn_case14_sandbox"


def play(agent, e, seed, steps):
    """Actions chosen and env infos over ``steps`` steps of an episode with env seed ``seed``."""
    e.set_id(0)
    e.seed(seed)
    obs = e.reset()
    agent.reset(obs)
    agent.seed(seed)
    chosen, infos = [], []
    for _ in range(steps):
        action = agent.act(obs, 0.0, False)
        chosen.append(action)
        obs, _, done, info = e.step(action)
        infos.append(info)
        if done:
            break
    return chosen, infos


def eager_agent(e, **overrides):
    """An agent that searches at every step (threshold 0), so that the search is exercised."""
    return load_agent(e.action_space, MODELS / CASE14, {"rho_threshold": 0.0, **overrides})


def test_actions_are_legal_and_searches_happen():
    e = env(CASE14)
    agent = eager_agent(e)
    chosen, infos = play(agent, e, seed=1, steps=40)
    assert len(chosen) == 40 and agent.n_searches == 40 and agent.n_simulate > 40
    assert not any(i["is_illegal"] or i["is_ambiguous"] for i in infos)
    assert any(a != e.action_space({}) for a in chosen)


def test_falls_back_to_do_nothing_when_every_candidate_fails(monkeypatch):
    e = env(CASE14)
    agent = eager_agent(e)
    e.seed(0)
    obs = e.reset()
    monkeypatch.setattr(type(obs), "simulate", lambda self, action, *a, **k: (_ for _ in ()).throw(RuntimeError()))
    assert agent.act(obs, 0.0) == e.action_space({})
    assert agent.last_label == "do-nothing" and agent.n_simulate > 1


def test_act_never_raises(monkeypatch):
    e = env(CASE14)
    agent = eager_agent(e)
    obs = e.reset()
    monkeypatch.setattr(agent.policy, "scores", lambda obs: 1 / 0)
    assert agent.act(obs, 0.0) == e.action_space({})
    assert agent.last_label.startswith("fallback")


def test_seeded_runs_are_identical():
    e = env(CASE14)
    first, _ = play(eager_agent(e), e, seed=3, steps=30)
    second, _ = play(eager_agent(e), e, seed=3, steps=30)
    assert first == second


def test_k_limits_the_action_set():
    e = env(CASE14)
    agent = eager_agent(e, k=3)
    e.seed(0)
    obs = e.reset()
    agent.act(obs, 0.0)
    assert agent.n_simulate <= 1 + 3  # do-nothing + at most K candidates (no line is out)


def test_safe_grid_does_not_search():
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, {"rho_threshold": 5.0})
    play(agent, e, seed=0, steps=10)
    assert agent.n_searches == 0 and agent.n_simulate == 10  # only do-nothing is simulated


def test_prefilter_drops_cooldown_and_no_op_and_strips_disconnected():
    e = env(CASE14)
    agent = eager_agent(e)
    obs = e.reset()
    table, asp = agent.table, e.action_space
    all_idx = np.arange(len(table))
    kept = [label for label, _ in table_candidates(obs, table, all_idx, asp)]
    changes = [
        np.any((t > 0) & (t != obs.topo_vect[table.sub_slices[s]]))
        for s, t in zip(table.sub_ids, table.targets, strict=True)
    ]
    assert kept == [f"table:{i}" for i in np.flatnonzero(changes)] and 0 < len(kept)
    sub = int(table.sub_ids[0])
    obs.time_before_cooldown_sub[sub] = 2
    kept = {label for label, _ in table_candidates(obs, table, all_idx, asp)}
    assert all(f"table:{i}" not in kept for i in np.flatnonzero(table.sub_ids == sub))
    obs.time_before_cooldown_sub[sub] = 0
    where = table.sub_slices[sub]
    obs.topo_vect[where] = np.where(table.targets[0] > 0, table.targets[0], obs.topo_vect[where])
    assert "table:0" not in {label for label, _ in table_candidates(obs, table, all_idx, asp)}


def test_prefilter_strips_bus_assignments_of_disconnected_elements():
    e = env(CASE14)
    table = eager_agent(e).table
    for i in range(len(table)):
        obs = e.reset()
        where = table.sub_slices[int(table.sub_ids[i])]
        set_positions = where.start + np.flatnonzero(table.targets[i] > 0)
        obs.topo_vect[set_positions[0]] = -1
        (label, action), *_ = list(table_candidates(obs, table, np.array([i]), e.action_space)) or [(None, None)]
        if action is not None:
            break
    else:
        pytest.fail("no table action stays a change once one of its elements is disconnected")
    set_bus = np.asarray(action.set_bus)
    assert label == f"table:{i}" and set_bus[set_positions[0]] == 0
    assert np.array_equal(set_bus[set_positions[1:]], table.targets[i][table.targets[i] > 0][1:])


def test_revert_targets_bus_one_only_for_connected_elements():
    e = env(CASE14)
    obs = e.reset()
    assert reverts(obs, e.action_space) == []
    sub = 1
    where = slice(int(e.sub_info[:sub].sum()), int(e.sub_info[: sub + 1].sum()))
    obs.topo_vect[where.start] = 2
    obs.topo_vect[where.start + 1] = -1
    ((label, action),) = reverts(obs, e.action_space)
    target = np.asarray(action.set_bus)[where]
    assert label.startswith("revert:") and target[0] == 1 and target[1] == 0 and np.all(target[2:] == 1)


@pytest.mark.parametrize("name", ["l2rpn_neurips_2020_track1", "l2rpn_neurips_2020_track2"])
def test_competition_grids_play_legal_steps(name):
    if not any(m.name == name for m in MODELS.iterdir()):
        pytest.skip(f"no model folder for {name}")
    made = env(name)
    envs = [made[m] for m in made.keys()] if hasattr(made, "keys") else [made]
    for e in envs:
        agent = make_agent(e, SUBMISSION)
        _, infos = play(agent, e, seed=0, steps=5)
        assert len(infos) == 5 and not any(i["is_illegal"] for i in infos)


def test_redispatch_shifts_move_generation_between_two_generators():
    e = env(CASE14)
    obs = e.reset(seed=0, options={"time serie id": 0})
    base = SimpleNamespace(action=e.action_space({}), label="do-nothing")
    shifts = list(redispatch_shifts(obs, e.action_space, base))
    n = int(e.gen_redispatchable.sum())
    assert 0 < len(shifts) <= n * (n - 1)
    for label, action, (up, down) in shifts:
        amounts = np.asarray(action.redispatch)
        assert amounts[up] > 0 and amounts[down] == pytest.approx(-amounts[up]) and np.count_nonzero(amounts) == 2
        assert amounts[up] <= e.gen_max_ramp_up[up] + 1e-6 and -amounts[down] <= e.gen_max_ramp_down[down] + 1e-6
        assert label.startswith("do-nothing+shift:")


def test_reserved_shifts_keep_a_ramp_from_the_limits():
    e = env(CASE14)
    obs = e.reset(seed=0, options={"time serie id": 0})
    base = SimpleNamespace(action=e.action_space({}), label="do-nothing")
    space = e.action_space
    gen = int(np.flatnonzero(space.gen_redispatchable)[0])
    obs.gen_p[gen] = space.gen_pmax[gen] - space.gen_max_ramp_up[gen] / 2  # half a ramp below its pmax
    ups = {pair[0] for *_, pair in redispatch_shifts(obs, space, base)}
    reserved = list(redispatch_shifts(obs, space, base, reserve=True))
    assert gen in ups and reserved and gen not in {up for *_, (up, _) in reserved}
    for _, action, (up, down) in reserved:
        after = obs.gen_p + np.asarray(action.redispatch)
        assert after[up] <= space.gen_pmax[up] - space.gen_max_ramp_up[up] + 1e-6
        assert after[down] >= space.gen_pmin[down] + space.gen_max_ramp_down[down] - 1e-6


def test_redispatch_unwind_goes_back_towards_zero():
    e = env(CASE14)
    obs = e.reset(seed=0, options={"time serie id": 0})
    assert redispatch_unwind(obs, e.action_space) == []
    gen = int(np.flatnonzero(e.gen_redispatchable)[0])
    obs.target_dispatch[gen] = 3 * e.gen_max_ramp_down[gen]
    ((label, action),) = redispatch_unwind(obs, e.action_space)
    assert label == "unwind-redispatch"
    assert np.asarray(action.redispatch)[gen] == pytest.approx(-e.gen_max_ramp_down[gen])


def test_redispatch_unwind_is_balanced_so_grid2op_settles_it_in_the_step():
    """Targets held both ways come back by the same total on each side, within every ramp: grid2op realises
    the change in the step (actual dispatch = target after it), so its optimiser does not keep running. Each
    generator by its own ramp (the unwind before) left target [10, 0, ...] and actual [10, -9.5, ..., -0.5]."""
    e = env(CASE14)
    space = e.action_space
    obs = e.reset(seed=0, options={"time serie id": 0})
    slow, fast = 0, 5  # ramps 5 and 15 MW a step
    for _ in range(3):  # 15 MW held: the slow generator up, the fast one down
        obs, _, done, info = e.step(space({"redispatch": [(slow, 5.0), (fast, -5.0)]}))
        assert not (done or info["is_illegal"] or info["is_ambiguous"])
    obs, *_ = e.step(space({}))
    assert np.allclose(obs.actual_dispatch, obs.target_dispatch, atol=1e-3)
    ((_, action),) = redispatch_unwind(obs, space)
    change = np.asarray(action.redispatch)
    assert change.sum() == pytest.approx(0.0, abs=1e-6)
    assert change[slow] == pytest.approx(-space.gen_max_ramp_down[slow]) and change[fast] == pytest.approx(5.0)
    obs, _, done, info = e.step(action)
    assert not done and np.allclose(obs.actual_dispatch, obs.target_dispatch, atol=1e-3)
    assert obs.target_dispatch[slow] == pytest.approx(10.0) and obs.target_dispatch[fast] == pytest.approx(-10.0)


def test_a_dispatch_the_schedule_takes_to_a_limit_before_it_can_be_unwound_is_endangered():
    """Generated track-1 week 2012-08-26: a unit held 19.6 MW down while its schedule wound to zero went below Pmin
    (grid2op does not re-check a settled dispatch) and the episode ended in infeasible redispatching. Endangered:
    the schedule, moving on as fast as it last moved, brings the held unit within reach of its limit before the
    balanced unwind can bring the dispatch back; only the direction the dispatch pushes counts."""
    e = env(CASE14)
    space = e.action_space
    obs = e.reset(seed=0, options={"time serie id": 0})
    assert not redispatch_endangered(obs, space)  # nothing held
    forecast = np.asarray(obs.get_forecasted_inj()[0], dtype=np.float64)
    obs.actual_dispatch[:] = obs.gen_p - forecast  # the schedule is the forecast: no move from it
    up, down = 0, 1  # ramps 5 and 10 MW; Pmin 0, Pmax 140
    target = np.zeros(len(forecast))
    target[up], target[down] = 20.0, -20.0  # the unwind brings them back 5 MW a step: 4 steps, and one more
    moving = np.zeros(len(forecast))

    def judged(unit: int, move: float) -> bool:
        moving[:] = 0.0
        moving[unit] = move
        return redispatch_endangered(obs, space, moving, target)

    assert forecast[down] - 20.0 > 5 * 5.0 + 10.0  # far from Pmin while the schedule stands still
    assert not judged(down, 0.0) and not judged(down, -5.0)  # 25 MW more in 5 steps: still above Pmin
    assert judged(down, -10.0)  # 50 MW in 5 steps: below Pmin before it is back
    assert not judged(down, +10.0)  # the schedule rises away from Pmin
    assert judged(up, +10.0) and not judged(up, -10.0)  # the raised unit, towards Pmax
    obs.target_dispatch[:] = target  # the observation's own target by default
    moving[:] = 0.0
    moving[down] = -10.0
    assert not redispatch_endangered(obs, space) and redispatch_endangered(obs, space, moving)


def test_a_stack_of_targets_is_judged_as_each_alone():
    """The guard judges all its candidate shifts in one call: a stack of targets gives each row the verdict (and
    the unwind the change) it gets alone."""
    e = env(CASE14)
    space = e.action_space
    obs = e.reset(seed=0, options={"time serie id": 0})
    rng = np.random.default_rng(10000)
    targets = rng.choice([0.0, 0.05, 3.0, -3.0, 20.0, -20.0, 60.0, -60.0], size=(64, obs.n_gen))
    targets[:, ~np.asarray(space.gen_redispatchable)] = 0.0
    targets[0] = 0.0  # nothing held
    targets[1] = np.where(targets[1] > 0, targets[1], 0.0)  # one side only
    moving = rng.normal(0.0, 8.0, size=obs.n_gen)
    verdicts = redispatch_endangered(obs, space, moving, targets)
    alone = [redispatch_endangered(obs, space, moving, t) for t in targets]
    assert verdicts.shape == (64,) and verdicts.tolist() == alone and 0 < sum(alone) < 64
    assert np.array_equal(unwind_change(targets, space), np.stack([unwind_change(t, space) for t in targets]))
    assert redispatch_endangered(obs, space, moving, np.zeros((3, obs.n_gen))).tolist() == [False] * 3


def test_redispatch_plays_legal_shifts():
    e = env(CASE14)
    agent = eager_agent(e, redispatch=True)
    labels = []
    obs = e.reset(seed=1, options={"time serie id": 0})
    agent.reset(obs)
    for _ in range(15):
        action = agent.act(obs, 0.0, False)
        labels.append(agent.last_label)
        obs, _, done, info = e.step(action)
        assert not (info["is_illegal"] or info["is_ambiguous"] or done)
    assert any("+shift:" in label for label in labels)


def fake_simulate(outcome):
    """An ``obs.simulate`` answering ``outcome(action)``: a max rho, or None for a game over."""
    ok = {"is_illegal": False, "is_ambiguous": False, "exception": []}

    def simulate(action, *args, **kwargs):
        value = outcome(action)
        done = value is None
        return SimpleNamespace(rho=np.array([0.0 if done else value])), 0.0, done, ok

    return simulate


@pytest.mark.parametrize("lost", [False, True])
def test_without_a_screen_the_rest_of_the_table_is_simulated_only_when_do_nothing_ends_the_game(lost):
    """widen_rho 1.0 and no screen: the action set (k = 1) leaves the overload; the rest of the table cannot be
    screened, so it is simulated only when do-nothing ends the game (what ``widen_when_lost`` did)."""
    e = env(CASE14)
    agent = eager_agent(e, k=1, widen_rho=1.0)
    obs = e.reset()
    do_nothing = e.action_space({})
    # do-nothing ends the game (None) or merely overloads; no candidate clears the overload
    obs.simulate = fake_simulate(lambda action: (None if lost else 1.6) if action == do_nothing else 1.5)
    agent.act(obs, 0.0)
    n_changes = len(list(table_candidates(obs, agent.table, np.arange(len(agent.table)), e.action_space)))
    assert agent.n_simulate == (1 + n_changes if lost else 2)


def test_redispatch_when_do_nothing_and_every_topology_fail():
    e = env(CASE14)
    agent = eager_agent(e, redispatch=True)
    obs = e.reset(seed=0, options={"time serie id": 0})
    shifted = lambda action: np.any(np.asarray(action.redispatch) != 0)  # noqa: E731
    obs.simulate = fake_simulate(lambda action: 1.2 if shifted(action) else None)
    action = agent.act(obs, 0.0)
    assert agent.last_label.startswith("do-nothing+shift:") and shifted(action)


def test_a_policy_set_on_the_agent_is_the_one_that_ranks():
    """ES rollouts replace the agent's policy with θ's: the pipeline must rank with that one."""
    e = env(CASE14)
    agent = eager_agent(e, k=1)

    class Last:
        def scores(self, obs):
            return np.arange(len(agent.table), dtype=np.float64)  # the last row ranks first

    agent.policy = Last()
    assert agent.pipeline.policy is agent.policy
    ranked, real = [], agent.pipeline._table_candidates
    agent.pipeline._table_candidates = lambda obs, ranking: ranked.append(int(ranking[0])) or real(obs, ranking)
    obs = e.reset(seed=0, options={"time serie id": 0})
    agent.act(obs, 0.0)
    assert ranked[0] == len(agent.table) - 1  # the risk step ranked the table with the policy set on the agent


def test_a_bus_on_a_line_maintenance_takes_out_next_step_is_stripped():
    """obs.simulate of a topology that gives a bus to a line whose maintenance begins next step keeps the line in,
    and the environment takes it out (track-1 validation seed 50692 split its grid so): the candidate is played
    without that bus, which simulate then judges as the environment plays it."""
    e = env("l2rpn_neurips_2020_track1").copy()
    e.set_id(0)
    e.seed(0)
    ahead = np.asarray(e.reset().time_next_maintenance)
    line = int(np.argmin(np.where(ahead > 1, ahead, 10**6)))  # the first planned maintenance
    e.fast_forward_chronics(int(ahead[line]) - 1)
    obs, cls = e.get_obs(), type(e.action_space)
    assert obs.time_next_maintenance[line] == 1 and obs.line_status[line]
    sub, end = int(cls.line_or_to_subid[line]), int(cls.line_or_pos_topo_vect[line])
    where = slice(int(cls.sub_info[:sub].sum()), int(cls.sub_info[: sub + 1].sum()))
    load = int(np.flatnonzero(cls.load_to_subid == sub)[0])
    target = np.ones(where.stop - where.start, dtype=int)
    target[[end - where.start, int(cls.load_pos_topo_vect[load]) - where.start]] = 2  # the load alone on that line
    whole = e.action_space({"set_bus": {"substations_id": [(sub, target)]}})
    assert not obs.simulate(whole)[2]  # simulate keeps the line in ...
    assert e.copy().step(whole)[2]  # ... the environment takes it out: the load is stranded
    kept = prefilter(obs, sub, target, where)
    assert kept[end - where.start] == 0 and np.array_equal(
        np.delete(kept, end - where.start), np.delete(target, end - where.start)
    )
    stripped = e.action_space({"set_bus": {"substations_id": [(sub, kept)]}})
    assert obs.simulate(stripped)[2]  # judged as played: game over, dropped
    screen = Screen.build(e.action_space, [], e.parameters)
    assert screen.score(obs, [stripped]).risk[0] == np.inf
    obs.topo_vect[end] = 2  # only the leaving line's end off bus 1: nothing to revert there
    assert not any(label == f"revert:{cls.name_sub[sub]}" for label, _ in reverts(obs, e.action_space))
