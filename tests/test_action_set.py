"""training/action_set.py: the unitary topologies it simulates (counted by hand on case14), the substation rings
and the per-state candidate list, critical-state detection (line attacks read from grid2op's step info, by hand
and on track 1, through play_episode), the ranking and the labels on hand-made records, the refused seeds, and the
CLI end to end on l2rpn_case14_sandbox: rerunning resumes from states.jsonl without playing again, extending the
episodes plays only the new ones and gives what a fresh build gives, a stop between the two writes of an episode
resumes to exactly the fresh build, a folder refuses other settings and names them, and the outputs load
(actions.json with ActionTable, labels.npz without pickle, MANIFEST.json of an installed model folder)."""

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from submission.actions import ActionTable, save_table
from submission.features import DEFAULT_ATTRIBUTES, extract
from submission.signature import grid_signature
from tests.helpers import env
from training import action_set as ab
from training import table_folder
from training.manifest import sha256
from training.scenarios import make_env

CASE14 = "l2rpn_case14_sandbox"

# Unitary topologies of one substation, as grid2op enumerates them for the builder: element 0 stays on bus 1
# (the two buses are interchangeable), so n elements give 2^(n-1) assignments, the reference one included; an
# assignment is dropped when one bus holds no line end, i.e. once per non-empty subset of the m loads and
# generators: 2^(n-1) - (2^m - 1); a substation left with fewer than 2 is skipped. Per case14 substation (n, m):
# 0 (3, 1): 3   1 (6, 2): 29   2 (4, 2): 5   3 (6, 1): 31   4 (5, 1): 15   5 (7, 3): 57   6 (3, 0): 4
# 7 (2, 1): 1 -> 0   8 (5, 1): 15   9 (3, 1): 3   10 (3, 1): 3   11 (3, 1): 3   12 (4, 1): 7   13 (3, 1): 3
CASE14_TOPOLOGIES = [3, 29, 5, 31, 15, 57, 4, 0, 15, 3, 3, 3, 7, 3]


def unitary(action_space, sub):
    """The builder's enumeration (``play_episode``) for one substation."""
    return action_space.get_all_unitary_topologies_set(action_space, sub_id=sub)


def bus_groups(action) -> frozenset:
    """The partition of a substation's elements that a set_bus action makes, as sets of (kind, name)."""
    by_bus: dict[int, set] = {}
    for kind, pairs in action.as_serializable_dict()["set_bus"].items():
        for name, bus in pairs:
            by_bus.setdefault(bus, set()).add((kind, name))
    return frozenset(frozenset(group) for group in by_bus.values())


# ---------------------------------------------------------------------------------------------------------------
# the unitary topologies the builder simulates
# ---------------------------------------------------------------------------------------------------------------
def test_unitary_topologies_of_case14_substation_2_by_hand():
    asp = env(CASE14).action_space
    load, gen = ("loads_id", "load_2_1"), ("generators_id", "gen_2_1")
    line_a, line_b = ("lines_or_id", "2_3_5"), ("lines_ex_id", "1_2_2")
    expected = {  # every split of {load, gen, a, b} in two where each bus keeps a line end, and the reference
        frozenset([frozenset([load, gen, line_a, line_b])]),
        frozenset([frozenset([load, gen, line_a]), frozenset([line_b])]),
        frozenset([frozenset([load, gen, line_b]), frozenset([line_a])]),
        frozenset([frozenset([load, line_a]), frozenset([gen, line_b])]),
        frozenset([frozenset([load, line_b]), frozenset([gen, line_a])]),
    }
    found = [bus_groups(a) for a in unitary(asp, 2)]
    assert len(found) == 5 and set(found) == expected


def test_unitary_topology_counts_unique_valid_and_loadable(tmp_path):
    grid = env(CASE14)
    asp = grid.action_space
    per_sub = [unitary(asp, s) for s in range(grid.n_sub)]
    assert [len(acts) for acts in per_sub] == CASE14_TOPOLOGIES
    starts = np.concatenate([[0], np.cumsum(grid.sub_info)])
    line_ends = set(grid.line_or_pos_topo_vect) | set(grid.line_ex_pos_topo_vect)
    obs = grid.reset(seed=10000, options={"time serie id": 0})
    keys, n_dropped = [], 0
    for sub, acts in enumerate(per_sub):
        for action in acts:
            set_bus = np.asarray(action.set_bus)
            here = np.arange(starts[sub], starts[sub + 1])
            assert np.all(np.isin(set_bus[here], [1, 2])) and np.all(np.delete(set_bus, here) == 0)
            for bus in (1, 2):  # no load or generator alone on a bus
                on_bus = here[set_bus[here] == bus]
                assert on_bus.size == 0 or line_ends & set(on_bus.tolist())
            assert not action.is_ambiguous()[0]
            sim_obs, _, done, info = obs.simulate(action)
            assert not info["is_illegal"] and not info["is_ambiguous"]  # legal now, in the reference topology
            # a split that leaves a line end alone may not solve: the builder drops it rather than ranking it
            dropped = done or bool(info["exception"])
            assert (ab.simulated_risk(obs, action) is None) == dropped
            n_dropped += dropped
            key = ab.action_key(action.as_serializable_dict())
            assert asp(json.loads(key)) == action  # the key is the action, by element names
            keys.append(key)
    assert len(set(keys)) == len(keys) == sum(CASE14_TOPOLOGIES)
    assert 0 < n_dropped < len(keys) // 2
    save_table(tmp_path / "all.json", [json.loads(k) for k in keys], asp)
    table = ActionTable(tmp_path / "all.json", asp)
    assert len(table) == len(keys)
    assert np.bincount(table.sub_ids, minlength=grid.n_sub).tolist() == CASE14_TOPOLOGIES


def test_action_key_is_canonical():
    a = {"set_bus": {"lines_or_id": [["x", 2]], "loads_id": [["l", 1]]}}
    b = {"set_bus": {"loads_id": [["l", 1]], "lines_or_id": [["x", 2]]}}
    assert ab.action_key(a) == ab.action_key(b) and json.loads(ab.action_key(a)) == a
    assert ab.action_key(a) != ab.action_key({"set_bus": {"lines_or_id": [["x", 1]], "loads_id": [["l", 1]]}})


# ---------------------------------------------------------------------------------------------------------------
# which substations, in which order, within the budget
# ---------------------------------------------------------------------------------------------------------------
def test_substation_rings_by_hand():
    grid = env(CASE14)
    # case14 lines as edges: 13-{8,12}; 8-{3,6,9,13}; 12-{5,11,13}; 3-{1,2,4,6,8}; 6-{3,7,8}; 9-{8,10}; 5-{4,10,11,12}
    assert ab.substation_rings(grid, [13]) == [13, 8, 12, 3, 6, 9, 5, 11, 1, 2, 4, 7, 10, 0]
    assert ab.substation_rings(grid, [7]) == [7, 6, 3, 8, 1, 2, 4, 9, 13, 0, 5, 10, 12, 11]
    islanded = SimpleNamespace(n_sub=4, line_or_to_subid=[0, 1], line_ex_to_subid=[1, 2])
    assert ab.substation_rings(islanded, [2]) == [2, 1, 0, 3]  # unreachable substations come last


def hot_obs(grid, cooldown_subs=()):
    """An observation stand-in whose three most loaded lines are 8_13_11, 12_13_14 and 8_9_10."""
    rho = np.full(grid.n_line, 0.3)
    rho[[11, 14, 10]] = [1.2, 1.1, 1.0]
    cooldown = np.zeros(grid.n_sub, dtype=int)
    cooldown[list(cooldown_subs)] = 3
    return SimpleNamespace(rho=rho, time_before_cooldown_sub=cooldown)


def build_args(**changes) -> ab.BuildArgs:
    base = {"env": CASE14, "episodes": 1, "seed": 10000, "budget": 25, "sub_cap": 100, "critical_rho": 0.8}
    return ab.BuildArgs(**{**base, "max_steps": 5, **changes})


def test_candidates_nearest_first_skip_cooldown_and_stop_at_budget():
    grid = env(CASE14)
    per_sub = [[f"{s}:{i}" for i in range(n)] for s, n in enumerate(CASE14_TOPOLOGIES)]
    # rings from the hot lines' ends {8, 9, 12, 13}: 8 9 12 13 3 6 10 5 ...; substation 9 is in cooldown
    rng = np.random.default_rng(0)
    chosen = ab.candidate_actions(grid, hot_obs(grid, [9]), per_sub, build_args(budget=25), rng)
    assert chosen == per_sub[8] + per_sub[12] + per_sub[13]  # 15 + 7 + 3 = 25
    chosen = ab.candidate_actions(grid, hot_obs(grid, [9]), per_sub, build_args(budget=24), rng)
    assert chosen == per_sub[8] + per_sub[12] + per_sub[13][:2]
    chosen = ab.candidate_actions(grid, hot_obs(grid), per_sub, build_args(budget=40), rng)
    assert chosen == per_sub[8] + per_sub[9] + per_sub[12] + per_sub[13] + per_sub[3][:12]


def test_candidates_sample_large_substations_without_repeats():
    grid = env(CASE14)
    per_sub = [[f"{s}:{i}" for i in range(n)] for s, n in enumerate(CASE14_TOPOLOGIES)]
    args = build_args(budget=12, sub_cap=5)

    def draw(seed):
        return ab.candidate_actions(grid, hot_obs(grid, [9]), per_sub, args, np.random.default_rng(seed))

    chosen = draw(10000)
    # substation 8 (15 actions) and 12 (7) are sampled down to 5 each, then 2 of substation 13's 3
    assert len(chosen) == 12 and len(set(chosen)) == 12
    assert set(chosen[:5]) < set(per_sub[8]) and set(chosen[5:10]) < set(per_sub[12])
    assert chosen[10:] == per_sub[13][:2]
    assert draw(10000) == chosen and draw(10001) != chosen  # the episode's generator decides the sample


# ---------------------------------------------------------------------------------------------------------------
# critical states
# ---------------------------------------------------------------------------------------------------------------
def fake_obs(max_rho):
    return SimpleNamespace(rho=np.array([0.1, max_rho, 0.4]))


def test_is_critical_by_hand():
    assert not ab.is_critical(fake_obs(0.79), 0.7, 0.8, False)
    assert ab.is_critical(fake_obs(0.80), 0.7, 0.8, False)  # the threshold itself is critical
    assert ab.is_critical(fake_obs(0.30), None, 0.8, False)  # do-nothing simulated to end the game
    assert ab.is_critical(fake_obs(0.30), 0.3, 0.8, True)  # a line attack started at the last step

    obs = env(CASE14).reset(seed=10000, options={"time serie id": 0})
    peak = float(obs.rho.max())
    assert ab.is_critical(obs, peak, peak, False) and not ab.is_critical(obs, peak, peak + 1e-3, False)


def attack_info(lines=None, duration=0, n_line=4):
    """An ``env.step`` info as grid2op writes it: a bool mask of the attacked lines (None: no attack) and the steps
    the attack has left."""
    mask = None if lines is None else np.isin(np.arange(n_line), lines)
    return {"opponent_attack_line": mask, "opponent_attack_sub": None, "opponent_attack_duration": duration}


def test_attack_started_by_hand():
    none, a3, a2, a1 = attack_info(), attack_info([1], 3), attack_info([1], 2), attack_info([1], 1)
    assert not ab.attack_started(none, None) and not ab.attack_started(none, a3)
    assert not ab.attack_started(attack_info([], 3), none)  # the opponent acted but cut no line
    assert ab.attack_started(a3, None) and ab.attack_started(a3, {}) and ab.attack_started(a3, none)
    assert not ab.attack_started(a2, a3) and not ab.attack_started(a1, a2)  # the same attack, one step less left
    assert ab.attack_started(attack_info([1], 3), a1)  # a new attack on the same line right after the last one
    assert ab.attack_started(attack_info([2], 2), a3) and ab.attack_started(attack_info([1, 2], 2), a3)
    assert ab.attack_started(a3, a3)  # as many steps left as the step before: the attack began again


TRACK1 = "l2rpn_neurips_2020_track1"


def test_a_line_attack_on_track1_is_critical_at_its_first_step_only():
    grid = make_env(TRACK1)
    try:
        obs = grid.reset(seed=10000, options={"time serie id": 0})
        assert obs.time_since_last_attack.size == 0  # no alerts on track 1: the observation cannot tell
        previous, started, attacked = None, {}, set()
        for step in range(1, 300):
            obs, _, done, info = grid.step(grid.action_space({}))
            assert not done
            if ab.attack_started(info, previous):
                # only the attack can make this state critical: a low do-nothing risk, an unreachable threshold
                assert ab.is_critical(obs, 0.1, 10.0, True) and not ab.is_critical(obs, 0.1, 10.0, False)
                started[step] = int(info["opponent_attack_duration"])
            if info["opponent_attack_line"] is not None:
                attacked.add(step)
            previous = info
        assert started, "the opponent never attacked in 300 steps"
        # grid2op flags every step of an attack in info; only its first step starts it
        for first, duration in started.items():
            assert duration > 1 and set(range(first, first + duration)) <= attacked and first - 1 not in attacked
            assert not set(started) & set(range(first + 1, first + duration))
        assert attacked == set().union(*(range(f, f + d) for f, d in started.items()))
    finally:
        grid.close()


def test_episode_simulates_the_state_an_attack_starts(monkeypatch):
    """play_episode reads the attack from its own env.step infos: with a threshold no state reaches, its critical
    states are exactly those where do-nothing ends the game and those where an attack starts."""
    infos: list[dict] = []

    def recording_env(name):
        grid = make_env(name)
        reset, step = grid.reset, grid.step

        def logged_reset(*a, **k):
            obs = reset(*a, **k)
            infos.clear()  # grid2op's reset plays a step of its own
            return obs

        def logged_step(action):
            result = step(action)
            infos.append(result[3])
            return result

        grid.reset, grid.step = logged_reset, logged_step
        return grid

    monkeypatch.setattr(ab, "make_env", recording_env)
    args = ab.BuildArgs(TRACK1, 1, 10000, budget=2, sub_cap=2, critical_rho=10.0, max_steps=160)
    records = ab.play_episode((args, 0, None))
    # infos[k] is the step that led to the state of step k + 1
    starts = {k + 1 for k, info in enumerate(infos) if ab.attack_started(info, infos[k - 1] if k else None)}
    assert starts & set(range(args.max_steps)), "no attack in the first steps of track 1's episode 0"
    steps = {r["step"] for r in records}
    assert steps == {r["step"] for r in records if r["dn_risk"] is None} | (starts & set(range(args.max_steps)))


# ---------------------------------------------------------------------------------------------------------------
# ranking, table size, labels (hand-made records)
# ---------------------------------------------------------------------------------------------------------------
HAND_RECORDS = [
    {
        "dn_risk": 0.95,
        "features": [1.0, 2.0],
        "results": {"a": 0.90, "b": 0.97, "c": 0.85, "g": 0.95, "w": 0.93, "x": 0.93},
    },
    {"dn_risk": 1.10, "features": [3.0, 4.0], "results": {"a": 1.05, "b": 0.99, "d": 1.20, "f": 1.0}},
    {"dn_risk": None, "features": [5.0, 6.0], "results": {"b": 1.5, "c": 0.5, "e": 0.99, "f": 1.0}},
    {"dn_risk": None, "features": [7.0, 8.0], "results": {"f": 1.0}},
]
# (resolved: risk < 1 and below do-nothing, whose risk counts as 2 when it ends the game; gain: sum of base - risk)
# a: 0.95-0.90 resolved, 1.10-1.05            -> 1, 0.10      b: 0.97 >= 0.95; 1.10-0.99 resolved; 2-1.5 -> 1, 0.61
# c: 0.95-0.85 resolved, 2-0.5 resolved       -> 2, 1.60      d: 1.20 >= 1.10                         -> not ranked
# e: 2-0.99 resolved                          -> 1, 1.01      f: 1.10-1.0, 2-1.0, 2-1.0 (1.0 is not < 1) -> 0, 2.10
# g: equal to do-nothing                      -> not ranked   w, x: 0.95-0.93 resolved each       -> 1, 0.02 (by key)
HAND_RANKING = [
    ("c", 2, 1.6),
    ("e", 1, 1.01),
    ("b", 1, 0.61),
    ("a", 1, 0.1),
    ("w", 1, 0.02),
    ("x", 1, 0.02),
    ("f", 0, 2.1),
]


def test_ranking_by_hand_resolved_first_then_gain():
    ranked = ab.rank_actions(HAND_RECORDS, keep=100)
    assert [k for k, _, _ in ranked] == [k for k, _, _ in HAND_RANKING]
    assert [r for _, r, _ in ranked] == [r for _, r, _ in HAND_RANKING]
    assert [g for _, _, g in ranked] == pytest.approx([g for _, _, g in HAND_RANKING], abs=1e-9)


@pytest.mark.parametrize("keep", [0, 1, 3, 7, 50])
def test_ranking_keeps_the_best_n(keep):
    ranked = ab.rank_actions(HAND_RECORDS, keep=keep)
    assert len(ranked) == min(keep, len(HAND_RANKING))
    assert [k for k, _, _ in ranked] == [k for k, _, _ in HAND_RANKING][:keep]


def test_labels_by_hand(tmp_path):
    keys = ["c", "f", "d"]  # "d" never improves on do-nothing but its risks are labels all the same
    table_folder.write_labels(tmp_path / "labels.npz", HAND_RECORDS, keys)
    with np.load(tmp_path / "labels.npz", allow_pickle=False) as data:
        assert sorted(data.files) == ["do_nothing_risk", "features", "risks"]
        assert all(data[k].dtype == np.float32 for k in data.files)
        np.testing.assert_array_equal(data["features"], [[1, 2], [3, 4], [5, 6], [7, 8]])
        nan = np.nan
        expected = [[0.85, nan, nan], [nan, 1.0, 1.2], [0.5, 1.0, nan], [nan, 1.0, nan]]
        np.testing.assert_array_equal(data["risks"], np.asarray(expected, np.float32))
        np.testing.assert_array_equal(data["do_nothing_risk"], np.asarray([0.95, 1.10, nan, nan], np.float32))


# ---------------------------------------------------------------------------------------------------------------
# seeds
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 99, 100, 9999])
def test_cli_refuses_non_training_seeds(seed, tmp_path, capsys):
    out = tmp_path / "work"
    assert ab.main(["--env", CASE14, "--seed", str(seed), "--out", str(out)]) == 2
    assert "not a training seed" in capsys.readouterr().err
    assert not out.exists()  # refused before anything is written


def test_episode_refuses_a_seed_below_10000(monkeypatch):
    monkeypatch.setattr(ab, "make_env", env)  # the cached env: the check is what is tested
    with pytest.raises(ValueError, match="not a training seed"):
        ab.play_episode((build_args(seed=9998), 1, None))  # episode 1 plays seed 9999


# ---------------------------------------------------------------------------------------------------------------
# the CLI end to end on case14, tiny settings
# ---------------------------------------------------------------------------------------------------------------
MAX_STEPS, BUDGET, CRITICAL_RHO, KEEP = 6, 30, 0.6, 8


def cli(out: Path, episodes: int, *extra: str) -> list[str]:
    return [
        *("--env", CASE14, "--episodes", str(episodes), "--seed", "10000", "--max-steps", str(MAX_STEPS)),
        *("--budget", str(BUDGET), "--sub-cap", "10", "--critical-rho", str(CRITICAL_RHO), "--keep", str(KEEP)),
        *("--out", str(out), *extra),
    ]


class SerialPool:
    """Stands in for the ProcessPoolExecutor: plays the jobs in this process and records the ones it was given."""

    played: list[tuple[int, str | None]] = []

    def __init__(self, max_workers: int = 1) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        return False

    def map(self, fn, jobs):
        jobs = list(jobs)
        SerialPool.played.extend((episode, mix) for _, episode, mix in jobs)
        return map(fn, jobs)


def run_serial(monkeypatch_ctx, argv) -> list[tuple[int, str | None]]:
    SerialPool.played = []
    monkeypatch_ctx.setattr(ab, "ProcessPoolExecutor", SerialPool)
    assert ab.main(argv) == 0
    return list(SerialPool.played)


def snapshot(out: Path) -> dict:
    with np.load(out / "labels.npz", allow_pickle=False) as data:
        labels = {k: data[k] for k in data.files}
    return {
        "states": (out / "states.jsonl").read_bytes(),
        "actions": (out / "actions.json").read_bytes(),
        "labels": labels,
        "done": json.loads((out / "episodes_done.json").read_text()),
        "build": json.loads((out / "build.json").read_text()),
    }


def same_labels(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    """A: 1 episode, the same command again, then 2 episodes in the same folder; B: 2 episodes fresh, installed."""
    root = tmp_path_factory.mktemp("action_set")
    a, b, model = root / "a", root / "b", root / "model"
    assert ab.main(cli(a, 1)) == 0
    first = snapshot(a)
    with pytest.MonkeyPatch.context() as mp:
        played_again = run_serial(mp, cli(a, 1))
    again = snapshot(a)
    with pytest.MonkeyPatch.context() as mp:
        played_extended = run_serial(mp, cli(a, 2))
    extended = snapshot(a)
    assert ab.main(cli(b, 2, "--install", str(model))) == 0
    return SimpleNamespace(
        a=a,
        b=b,
        model=model,
        first=first,
        again=again,
        extended=extended,
        fresh=snapshot(b),
        played_again=played_again,
        played_extended=played_extended,
    )


def records_of(states: bytes) -> list[dict]:
    return [json.loads(line) for line in states.decode().splitlines()]


def test_rerun_resumes_without_playing_and_writes_the_same_outputs(builds):
    assert builds.first["done"] == [[0, None]]
    assert builds.played_again == []  # every episode was in episodes_done.json
    assert builds.again["states"] == builds.first["states"]
    assert builds.again["actions"] == builds.first["actions"]
    assert same_labels(builds.again["labels"], builds.first["labels"])
    # build.json adds the calls' wall times
    assert builds.again["build"]["wall_seconds"] >= builds.first["build"]["wall_seconds"] > 0


def test_more_episodes_play_only_the_new_ones_and_match_a_fresh_build(builds):
    assert builds.played_extended == [(1, None)]
    assert builds.extended["states"].startswith(builds.first["states"])
    assert len(builds.extended["states"]) > len(builds.first["states"])
    assert builds.extended["done"] == builds.fresh["done"] == [[0, None], [1, None]]
    # resumed (a forked episode 0, an in-process episode 1) and fresh builds are identical: the seeds decide all
    assert builds.extended["states"] == builds.fresh["states"]
    assert builds.extended["actions"] == builds.fresh["actions"]
    assert same_labels(builds.extended["labels"], builds.fresh["labels"])


def test_state_records_are_critical_states_of_the_right_episodes(builds):
    records = records_of(builds.fresh["states"])
    scenarios = [Path(p).name for p in env(CASE14).chronics_handler.subpaths]
    assert {r["episode"] for r in records} == {0, 1}
    n_features = extract(env(CASE14).reset(seed=10000), DEFAULT_ATTRIBUTES).size
    for rec in records:
        assert rec["mix"] is None and rec["seed"] == 10000 + rec["episode"]
        assert rec["scenario"] == scenarios[rec["episode"]]  # episode i plays scenario i % n_scenarios
        assert 0 <= rec["step"] < MAX_STEPS
        assert rec["dn_risk"] is None or rec["max_rho"] >= CRITICAL_RHO
        assert 0 < len(rec["results"]) <= BUDGET and len(rec["features"]) == n_features
        assert all(math.isfinite(v) for v in rec["results"].values())
    steps = [(r["episode"], r["step"]) for r in records]
    assert steps == sorted(set(steps))  # one record per state, in play order


def test_actions_json_is_the_ranking_of_the_states(builds):
    asp = env(CASE14).action_space
    records = records_of(builds.fresh["states"])
    ranked = ab.rank_actions(records, KEEP)
    assert len(ab.rank_actions(records, 10**6)) > KEEP  # enough improving actions: the table is cut at N
    doc = json.loads(builds.fresh["actions"])
    assert doc["n_actions"] == len(doc["actions"]) == KEEP
    assert doc["grid_signature"] == grid_signature(asp)
    assert doc["meta"] == {"ranking": [{"resolved": r, "gain": g} for _, r, g in ranked], "n_states": len(records)}
    assert [ab.action_key(d) for d in doc["actions"]] == [k for k, _, _ in ranked]
    table = ActionTable(builds.b / "actions.json", asp)
    assert len(table) == KEEP and table.meta == doc["meta"]
    keys = [ab.action_key(a.as_serializable_dict()) for a in table.actions]
    assert len(set(keys)) == KEEP and keys == [k for k, _, _ in ranked]  # unique, rebuilt exactly


def test_labels_npz_holds_every_state_over_the_table(builds):
    records = records_of(builds.fresh["states"])
    keys = [ab.action_key(d) for d in json.loads(builds.fresh["actions"])["actions"]]
    labels = builds.fresh["labels"]
    assert labels["features"].shape == (len(records), len(records[0]["features"]))
    assert labels["risks"].shape == (len(records), KEEP) and labels["do_nothing_risk"].shape == (len(records),)
    for row, rec in enumerate(records):
        expected = [rec["results"].get(k, np.nan) for k in keys]
        np.testing.assert_array_equal(labels["risks"][row], np.asarray(expected, np.float32))
        np.testing.assert_array_equal(labels["features"][row], np.asarray(rec["features"], np.float32))
        dn = np.nan if rec["dn_risk"] is None else rec["dn_risk"]
        np.testing.assert_array_equal(labels["do_nothing_risk"][row], np.float32(dn))


def test_install_writes_config_and_manifest(builds):
    asp = env(CASE14).action_space
    model = builds.model
    assert (model / "actions.json").read_bytes() == builds.fresh["actions"]
    config = json.loads((model / "config.json").read_text())
    assert config["grid_signature"] == grid_signature(asp) and config["table"] == "actions.json"
    assert config["policy"] == "table-order" and config["k"] is None
    assert config["features"] == list(DEFAULT_ATTRIBUTES) and config["env_name"] == CASE14
    assert (config["rho_threshold"], config["revert_rho"]) == (0.95, 0.8)  # the CLI's defaults
    stage = json.loads((model / "MANIFEST.json").read_text())["action_table"]
    assert stage["files"] == {name: sha256(model / name) for name in ("actions.json", "config.json")}
    assert stage["commit"] and stage["created"] and stage["wall_seconds"] == builds.fresh["build"]["wall_seconds"]
    data = stage["data"]
    settings = {"env": CASE14, "episodes": 2, "seed": 10000, "budget": BUDGET, "sub_cap": 10}
    assert {k: data[k] for k in settings} == settings
    assert (data["critical_rho"], data["max_steps"], data["keep"]) == (CRITICAL_RHO, MAX_STEPS, KEEP)
    assert data["n_states"] == len(records_of(builds.fresh["states"])) and data["collector_model"] is None
    assert ActionTable(model / "actions.json", asp).meta["n_states"] == data["n_states"]


class Stop(Exception):
    """A stop (Ctrl-C, a killed job) at a chosen write."""


def test_resume_after_a_stop_between_the_two_writes_is_exact(builds, tmp_path, monkeypatch):
    work = tmp_path / "work"
    write_atomic = table_folder.write_atomic
    marked: list[str] = []

    def stop_before_marking_episode_1(path, text):
        if path.name == "episodes_done.json":
            marked.append(text)
            if len(marked) == 2:
                raise Stop
        write_atomic(path, text)

    monkeypatch.setattr(ab, "write_atomic", stop_before_marking_episode_1)
    with pytest.raises(Stop):
        run_serial(monkeypatch, cli(work, 2))
    monkeypatch.setattr(ab, "write_atomic", write_atomic)
    # episode 1's lines are written, it is not marked done; and the stop cut its last line short
    assert json.loads((work / "episodes_done.json").read_text()) == [[0, None]]
    assert {r["episode"] for r in records_of((work / "states.jsonl").read_bytes())} == {0, 1}
    states = (work / "states.jsonl").read_bytes()
    (work / "states.jsonl").write_bytes(states[: states.rindex(b"\n", 0, -1) + 20])

    assert run_serial(monkeypatch, cli(work, 2)) == [(1, None)]  # episode 0 is kept, episode 1 played again
    resumed = snapshot(work)
    assert resumed["states"] == builds.fresh["states"] and resumed["actions"] == builds.fresh["actions"]
    assert same_labels(resumed["labels"], builds.fresh["labels"]) and resumed["done"] == builds.fresh["done"]
    n_states = json.loads(resumed["actions"])["meta"]["n_states"]
    assert n_states == len(records_of(builds.fresh["states"]))
    assert not list(work.glob("*.tmp"))


def copy_folder(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for path in src.iterdir():
        (dst / path.name).write_bytes(path.read_bytes())
    return dst


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir())}


def test_build_json_records_the_settings(builds):
    settings = {"env": CASE14, "seed": 10000, "budget": BUDGET, "sub_cap": 10, "critical_rho": CRITICAL_RHO}
    expected = {**settings, "max_steps": MAX_STEPS, "collector_model": None}
    assert builds.first["build"]["settings"] == builds.fresh["build"]["settings"] == expected
    assert builds.extended["build"]["settings"] == expected  # --episodes grows, the settings stay


def test_resume_refuses_other_settings_and_names_them(builds, tmp_path, capsys, monkeypatch):
    work = copy_folder(builds.a, tmp_path / "work")
    before = folder_bytes(work)
    argv = cli(work, 2)
    argv[argv.index("--seed") + 1], argv[argv.index("--budget") + 1] = "10001", str(BUDGET + 1)
    SerialPool.played = []
    monkeypatch.setattr(ab, "ProcessPoolExecutor", SerialPool)
    assert ab.main(argv) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "seed 10000 (now 10001)" in err and f"budget {BUDGET} (now {BUDGET + 1})" in err
    assert "sub_cap" not in err and "episodes" not in err
    assert SerialPool.played == [] and folder_bytes(work) == before  # refused before anything is played or written
    # --episodes and the ranking's --keep are free: the same states, more of them or cut differently
    assert run_serial(monkeypatch, cli(work, 2)[:-4] + ["--keep", "3", "--out", str(work)]) == []


def test_resume_of_a_folder_without_recorded_settings(builds, tmp_path, capsys, monkeypatch):
    """A folder built before build.json held the settings: they are read back from its command, if it has one."""
    work = copy_folder(builds.a, tmp_path / "work")
    build = json.loads((work / "build.json").read_text())
    del build["settings"]
    build["command"] = "python -m training.action_set " + " ".join(cli(tmp_path / "elsewhere", 1))
    (work / "build.json").write_text(json.dumps(build))
    assert ab.recorded_settings(work) == builds.first["build"]["settings"]
    assert ab.main(cli(work, 2, "--max-steps", "7")) == 2
    assert "max_steps 6 (now 7)" in capsys.readouterr().err
    (work / "build.json").unlink()
    assert ab.recorded_settings(work) is None
    assert ab.main(cli(work, 2)) == 2
    assert "no record of the settings" in capsys.readouterr().err
    assert ab.resume_error(tmp_path / "new", build_args()) is None  # a folder with no states takes any settings


def test_nothing_to_rank_is_an_error(tmp_path, capsys):
    assert ab.main(cli(tmp_path / "empty", 0)) == 1
    assert "no critical state" in capsys.readouterr().err
    assert not (tmp_path / "empty" / "actions.json").exists()
