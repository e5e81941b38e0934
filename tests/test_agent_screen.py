"""The agent's screen -> confirm search: fewer simulations, same safety; without lightsim2grid it simulates alone."""

import builtins
import logging
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import MODELS, ROOT, env

from benchmarks import outlook_error
from submission import screen as screen_module
from submission.loader import load_agent
from submission.pipeline import OUTLOOK_DAY, OUTLOOK_STEPS, day_ahead
from submission.rules import reverts, table_candidates, table_label
from submission.screen import ScreenResult

CASE14 = "l2rpn_case14_sandbox"


def play(agent, e, seed, steps, scenario=0):
    e.set_id(scenario)
    obs = e.reset(seed=seed)
    agent.reset(obs)
    infos = []
    for _ in range(steps):
        obs, _, done, info = e.step(agent.act(obs, 0.0, False))
        infos.append(info)
        if done:
            break
    return infos


def test_screened_agent_plays_legal_steps_with_few_simulations():
    e = env(CASE14)
    eager = {"rho_threshold": 0.5}
    plain = load_agent(e.action_space, MODELS / CASE14, eager, parameters=e.parameters)
    screened = load_agent(e.action_space, MODELS / CASE14, {**eager, "screen": True}, parameters=e.parameters)
    assert plain.screen is None and screened.screen is not None
    plain_infos, screened_infos = play(plain, e, 1, 60), play(screened, e, 1, 60)
    assert len(screened_infos) == len(plain_infos) == 60
    assert not any(i["is_illegal"] or i["is_ambiguous"] for i in screened_infos)
    assert screened.n_searches == plain.n_searches == 60
    assert screened.n_simulate < plain.n_simulate / 5 and screened.n_screened > 10 * 60
    assert screened.n_fallbacks == screened.n_exceptions == 0
    records = screened.step_records
    assert sum(r["n_screened"] for r in records) == screened.n_screened
    assert sum(r["n_simulate"] for r in records) == screened.n_simulate


def test_quiet_steps_cost_no_simulation():
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, {"screen": True, "rho_threshold": 5.0, "revert_rho": 0.0})
    play(agent, e, 0, 20)
    assert agent.n_searches == 0 and agent.n_simulate == 0 and agent.n_screened >= 20


def test_without_lightsim2grid_the_agent_simulates_alone(monkeypatch, caplog):
    real_import = builtins.__import__

    def no_lightsim(name, *args, **kwargs):
        if name.startswith("lightsim2grid"):
            raise ImportError("no lightsim2grid here")
        return real_import(name, *args, **kwargs)

    e = env(CASE14)  # first: the env's own LightSimBackend is imported before the import fails for the agent
    monkeypatch.setattr(builtins, "__import__", no_lightsim)
    monkeypatch.setattr(screen_module, "_warned", set())
    with caplog.at_level(logging.WARNING):
        agent = load_agent(e.action_space, MODELS / CASE14, {"screen": True, "rho_threshold": 0.5})
    assert agent.screen is None and "lightsim2grid cannot be imported" in caplog.text
    infos = play(agent, e, 1, 10)
    assert len(infos) == 10 and agent.n_screened == 0 and agent.n_simulate > 10 * 3


def test_rows_the_screen_cannot_model_go_to_simulate(monkeypatch):
    e = env(CASE14)
    agent = load_agent(e.action_space, MODELS / CASE14, {"screen": True, "rho_threshold": 0.0, "k": 4})

    def nothing_modelled(obs, actions, table_index=None, contingencies=(), **_):
        return ScreenResult.unsupported(len(actions), len(contingencies))

    monkeypatch.setattr(agent.screen, "score", nothing_modelled)
    e.set_id(0)
    obs = e.reset(seed=0)
    agent.reset(obs)
    top = agent.policy.scores(obs).argsort(kind="stable")[::-1][:4]
    kept = list(table_candidates(obs, agent.table, top, e.action_space))
    agent.act(obs, 0.0, False)
    # do-nothing, then the policy's top 4 table actions that change something (no line is out), in order
    assert 0 < len(kept) and agent.n_simulate == 1 + len(kept) and agent.n_fallbacks == 0


@pytest.mark.parametrize("confirm", [1, 3])
def test_confirm_bounds_the_simulations_of_a_search(confirm):
    e = env(CASE14)
    agent = load_agent(
        e.action_space, MODELS / CASE14, {"screen": True, "rho_threshold": 0.0, "confirm": confirm, "k": 0}
    )
    e.set_id(0)
    obs = e.reset(seed=0)
    agent.reset(obs)
    agent.act(obs, 0.0, False)
    assert agent.n_simulate <= 1 + confirm and agent.n_screened > len(agent.table) / 2
    assert np.isfinite(agent.step_records[-1]["risk_before"])


def test_combinations_join_the_best_disjoint_shifts():

    from submission.redispatch import combinations

    class Act(str):
        def __add__(self, other):
            return Act(f"{self}&{other}")

    shifts = [(f"base+shift:{p}", Act(p), pair) for p, pair in [("ab", (0, 1)), ("ac", (0, 2)), ("cd", (2, 3)),
                                                                    ("ef", (4, 5)), ("gh", (6, 7))]]  # fmt: skip
    screened = np.array([0.9, 0.8, 0.85, np.nan, 0.95])  # best: ac, then cd (shares 2: skipped), ab (shares 0), gh
    combos = combinations(shifts, screened)
    assert [label for label, _ in combos] == ["base+shift:ac+shift:gh"]
    screened = np.array([0.9, 0.8, 0.7, 0.6, 0.95])  # ef, cd, ab (disjoint), then stop at three
    combos = combinations(shifts, screened)
    assert [a for _, a in combos] == ["ef&cd", "ef&cd&ab"]


def test_loss_topology_gain_plays_the_topology_that_lowers_the_losses_on_a_quiet_step():
    e = env(CASE14)
    quiet = {"screen": True, "rho_threshold": 5.0, "revert_rho": 5.0}
    agents = {g: load_agent(e.action_space, MODELS / CASE14, {**quiet, "loss_topology_gain": g}) for g in
              (None, 0.0, 1e5)}  # fmt: skip
    e.set_id(0)
    obs = e.reset(seed=10004)
    labels = {}
    for gain, agent in agents.items():
        agent.reset(obs)
        agent.act(obs, 0.0, False)
        labels[gain] = agent.step_records[-1]["label"]
    assert labels[None] == labels[1e5] == "do-nothing"  # off, or a gain no topology reaches: nothing to play
    agent = agents[0.0]
    found = list(table_candidates(obs, agent.table, np.arange(len(agent.table)), e.action_space))
    screened = agent.screen.score(obs, [e.action_space({})] + [action for _, action in found])
    losses = np.where(np.isfinite(screened.risk), screened.losses, np.inf)
    assert losses[1:].min() < losses[0]  # case14 has a table topology that lowers the losses here
    assert labels[0.0].startswith("table:") and agent.step_records[-1]["kind"] == "table"
    chosen = [label for label, _ in found].index(labels[0.0])
    assert losses[1 + chosen] < losses[0]
    assert (
        losses[1 + chosen] <= np.sort(losses[1:])[agent.settings.n_confirm - 1]
    )  # among the lowest-loss rows confirmed


def test_loss_topology_gain_on_a_loaded_quiet_step_plays_only_a_move_that_holds_on_the_outlook():
    e = env(CASE14)
    e.set_id(0)
    history = [e.reset(seed=10004)]
    for _ in range(OUTLOOK_DAY):  # do-nothing's trajectory: every step quiet and above revert_rho
        history.append(e.step(e.action_space({}))[0])
    assert min(float(o.rho.max()) for o in history) > 0.5
    loaded = {"screen": True, "rho_threshold": 5.0, "revert_rho": 0.5, "loss_topology_gain": 0.0}
    now = history[OUTLOOK_DAY]

    def played(halve=False):
        agent = load_agent(e.action_space, MODELS / CASE14, loaded)
        agent.reset(history[0])
        for obs in history[:OUTLOOK_DAY]:
            agent.act(obs, 0.0, False)
        assert {r["label"] for r in agent.step_records} == {"do-nothing"}  # less than a day seen: no outlook
        if halve:  # a day before, the injections of the outlook's steps were half what they were
            for ahead in OUTLOOK_STEPS:
                agent.pipeline.history[ahead] = tuple(x / 2 for x in agent.pipeline.history[ahead])
        agent.act(now, 0.0, False)
        return agent, agent.step_records[-1]["label"]

    def outlook(halve=False):  # the same steps ahead from the observations themselves
        seen = [(o.gen_p - o.actual_dispatch, o.load_p, o.load_q) for o in history]
        for ahead in OUTLOOK_STEPS:
            then = [x / 2 if halve else x for x in seen[ahead]]
            gen, p, q = (x + t - b for x, t, b in zip(seen[OUTLOOK_DAY], then, seen[0], strict=True))
            yield np.clip(gen, 0.0, e.action_space.gen_pmax), p, q

    def holds(agent, label, halve=False):
        action = agent.table[int(label.split(":")[1])]
        rows = [agent.screen.score(now, [e.action_space({}), action], injections=i) for i in outlook(halve)]
        risk = np.array([r.risk for r in rows])
        losses = np.array([r.losses for r in rows]).sum(axis=0)
        return bool(np.all(risk[:, 1] <= risk[:, 0] + 1e-3) and losses[1] < losses[0])

    agent, move = played()
    assert move.startswith("table:") and holds(agent, move)
    assert agent.pipeline.outlook(now)[0][1] == pytest.approx(next(outlook())[1])
    doctored, other = played(halve=True)
    assert not holds(doctored, move, halve=True)  # the same move fails the doctored outlook: another is played
    assert other != move and other.startswith("table:") and holds(doctored, other, halve=True)


def test_revert_loss_margin_keeps_a_topology_while_reverting_it_would_raise_the_losses():
    e = env(CASE14)
    quiet = {"screen": True, "rho_threshold": 5.0, "revert_rho": 5.0}
    agents = {m: load_agent(e.action_space, MODELS / CASE14, {**quiet, "revert_loss_margin": m}) for m in
              (None, 1e5, -1e5, 0.0)}  # fmt: skip
    table = agents[None].table
    e.set_id(0)
    obs = e.reset(seed=10004)
    moved = None
    for i in range(len(table)):  # a table topology that keeps the grid up, then the substation's cooldown
        _, _, done, info = obs.simulate(table[i])
        if not done and not info["is_illegal"]:
            moved = i
            break
    obs, _, done, _ = e.step(table[moved])
    for _ in range(4):
        obs, _, done, _ = e.step(e.action_space({}))
    assert not done and reverts(obs, e.action_space)
    labels = {}
    for margin, agent in agents.items():
        agent.reset(obs)
        agent.act(obs, 0.0, False)
        labels[margin] = agent.step_records[-1]["label"]
    assert labels[None].startswith("revert:") and labels[1e5] == labels[None]  # a huge margin: reverts as before
    assert labels[-1e5] == "do-nothing"  # no revert lowers the losses by 1e5 MW: the topology stays
    screen = agents[0.0].screen
    revert = dict(reverts(obs, e.action_space))[labels[None]]
    losses = screen.score(obs, [e.action_space({}), revert]).losses
    assert labels[0.0] == (labels[None] if losses[1] <= losses[0] else "do-nothing")


@pytest.mark.parametrize("shift_confirm", [None, 1])
def test_shift_confirm_ranks_shifts_under_a_running_dispatch_and_confirms_that_many(shift_confirm, monkeypatch):
    """A dispatch runs: without ``shift_confirm`` the screen cannot model a shift and every one is simulated; with
    it, the screen ranks them approximately and confirms ``shift_confirm`` (plus those it cannot rank at all)."""
    from submission.redispatch import shifts
    from submission.search import Evaluator

    e = env(CASE14)
    asp = e.action_space
    gens = np.flatnonzero(asp.gen_redispatchable)
    obs = e.reset(seed=0, options={"time serie id": 0})
    obs, _, done, _ = e.step(asp({"redispatch": [(int(gens[0]), 2.0), (int(gens[1]), -2.0)]}))
    assert not done and np.abs(obs.target_dispatch).sum() > 0
    config = {"screen": True, "redispatch": True, "rho_threshold": 0.0, "k": 0, "confirm": 1}
    agent = load_agent(asp, MODELS / CASE14, {**config, "shift_confirm": shift_confirm}, parameters=e.parameters)
    simulated = []
    real = Evaluator.__call__

    def spy(self, obs, action, *args, **kwargs):
        simulated.append(action)
        return real(self, obs, action, *args, **kwargs)

    monkeypatch.setattr(Evaluator, "__call__", spy)
    agent.reset(obs)
    agent.act(obs, 0.0, False)
    label = agent.step_records[-1]["label"].split("+shift:")[0]  # the topology the shifts went on top of
    rows = {table_label(i): agent.table[i] for i in range(len(agent.table))}
    base = SimpleNamespace(label=label, action=rows.get(label, asp({})))
    every = list(shifts(obs, asp, base))
    single = [a for a in simulated if any(a == shift for _, shift, _ in every)]
    assert agent.step_records[-1]["kind"] == "redispatch" and agent.n_fallbacks == 0
    if shift_confirm is None:
        assert len(single) == len(every)
    else:
        dispatch = np.asarray(obs.actual_dispatch)  # any next dispatch: only whether rows are modelled matters
        result = agent.screen.score(obs, [a for _, a, _ in every], next_dispatch=dispatch, approximate_redispatch=True)
        ranked = np.isfinite(result.risk)
        assert ranked.any() and len(single) <= shift_confirm + int((~ranked).sum()) < len(every)


def test_each_episode_screens_on_a_new_simulator():
    """The screen's simulator (a lightsim2grid backend) keeps solver state from its last power flow; one kept from
    an earlier episode made the next episode's rows differ within the solver's tolerance and, on near-ties, its
    decisions (track-1 validation seed 50139: one agent played it in 493 steps, then in 115; a new agent, or
    ``reset`` dropping the simulator, 493 each time). ``reset`` gives each episode a new simulator, and the
    episode screens exactly as a fresh agent's does."""
    e = env(CASE14)
    used = load_agent(e.action_space, MODELS / CASE14, {"screen": True}, parameters=e.parameters)
    play(used, e, 0, 30, scenario=1)
    earlier = used.screen._sim
    assert earlier is not None
    e.set_id(0)
    obs = e.reset(seed=1)
    fresh = load_agent(e.action_space, MODELS / CASE14, {"screen": True}, parameters=e.parameters)
    actions = [action for _, action in table_candidates(obs, fresh.table, np.arange(len(fresh.table)), e.action_space)]
    results = []
    for agent in (used, fresh):
        agent.reset(obs)
        result = agent.screen.score(obs, actions)
        results.append(np.concatenate([result.risk, result.losses]))
    assert used.screen._sim is not earlier
    assert np.isfinite(results[0]).sum() > len(actions) // 2
    np.testing.assert_array_equal(results[0], results[1])


def test_the_outlook_benchmark_scores_persistence_and_the_outlook_on_a_committed_week(capsys):
    week = ROOT / "data" / "generated" / "track2_x1_week"
    errors = outlook_error.week_errors(next(w for w in (week / "chronics").iterdir() if w.is_dir()))
    assert set(errors) == {(what, a) for what in ("generation", "load") for a in OUTLOOK_STEPS}
    assert all(0.0 < kept < 1.0 and 0.0 < outlook < 1.0 for kept, outlook in errors.values())
    assert errors["load", max(OUTLOOK_STEPS)][1] < errors["load", max(OUTLOOK_STEPS)][0]  # a day's shape helps
    assert outlook_error.main([str(week)]) == 0 and "persistence" in capsys.readouterr().out
    now, before, then = (np.array([5.0, 1.0]),) * 3, (np.array([4.0, 2.0]),) * 3, (np.array([9.0, 0.0]),) * 3
    gen, load_p, _ = day_ahead(now, before, then, np.array([8.0, 8.0]))
    assert gen.tolist() == [8.0, 0.0] and load_p.tolist() == [10.0, -1.0]  # schedules within [0, pmax] only
