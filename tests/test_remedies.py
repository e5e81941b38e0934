"""training.remedies: the greedy cover of the hard losses, the install (the policy's ranking kept, the remedies
ranked after it, the MANIFEST), the topology space's fixed draw, and the CLI's refusals."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from submission.loader import make_agent
from submission.policy import top_k
from submission.screen import Screen
from tests.helpers import SUBMISSION, env
from training import remedies
from training.manifest import sha256

TRACK1 = "l2rpn_neurips_2020_track1"
#: the remedy of the pocket attack found on validation episode 50753 (docs/lookahead.md): substation 16 (bus 48)
POCKET = {"set_bus": {
    "loads_id": [("load_48_40", 1)],
    "generators_id": [("gen_48_21", 2), ("gen_48_22", 2), ("gen_48_23", 2), ("gen_48_24", 2)],
    "lines_or_id": [("48_49_135", 1), ("48_50_136", 2), ("48_53_141", 2), ("48_53_142", 2), ("48_65_164", 2),
                    ("48_65_165", 2), ("48_68_170", 2)],
    "lines_ex_id": [("46_48_130", 1), ("41_48_131", 2), ("41_48_132", 1), ("44_48_133", 1), ("47_48_134", 2)],
}}  # fmt: skip


def hard(table_best, better):
    return {"episode": 0, "mix": None, "line": 0, "do_nothing": 2.0, "table_best": table_best, "better": better}


def test_cover_picks_the_largest_total_reduction_beyond_the_table_and_the_picks_before():
    records = [
        hard(1.2, {"5": 1.0, "7": 1.05}),  # 5 brings 0.20, 7 0.15
        hard(1.1, {"7": 0.9}),  # 7 brings 0.20
        hard(1.3, {"5": 1.25, "9": 1.28}),  # 5 brings 0.05, 9 0.02
    ]
    # 7 first (0.35 against 5's 0.25); then 5 adds 0.05 on the first (1.05 -> 1.0) and 0.05 on the third; then 9
    # adds nothing (1.28 is above 5's 1.25), and is not picked
    assert remedies.cover(records, keep=5, min_gain=0.01) == [(7, 0.35, 2), (5, 0.1, 2)]
    assert remedies.cover(records, keep=1, min_gain=0.01) == [(7, 0.35, 2)]
    assert remedies.cover(records, keep=5, min_gain=0.2) == [(7, 0.35, 2)]  # 5's 0.1 is below the minimum
    assert remedies.cover([], keep=5, min_gain=0.01) == []
    # a topology within MARGIN of the table's best is a table row's tie, not a remedy
    tie = 1.1 - remedies.MARGIN / 2
    assert remedies.cover([hard(1.1, {"3": tie}), hard(1.2, {"3": tie})], keep=5, min_gain=0.01) == [(3, 0.1005, 1)]


def test_topology_space_draws_at_most_sample_per_substation_the_same_way_each_time():
    grid = env("l2rpn_case14_sandbox")
    full, subs = remedies.topology_space(grid.action_space, grid.n_sub, 10**6, 10000)
    drawn, drawn_subs = remedies.topology_space(grid.action_space, grid.n_sub, 5, 10000)
    again, _ = remedies.topology_space(grid.action_space, grid.n_sub, 5, 10000)
    counts, drawn_counts = np.bincount(subs, minlength=grid.n_sub), np.bincount(drawn_subs, minlength=grid.n_sub)
    assert np.array_equal(drawn_counts, np.minimum(counts, 5)) and counts.max() > 5
    assert [remedies.topology_key(a) for a in drawn] == [remedies.topology_key(a) for a in again]
    keys = {remedies.topology_key(a) for a in full}
    assert len(keys) == len(full) and {remedies.topology_key(a) for a in drawn} <= keys


class _Rows(list):
    """A table of a few rows, as ``look`` reads one."""

    @property
    def actions(self):
        return list(self)


def test_look_screens_every_line_at_once_as_one_line_at_a_time():
    grid = env("l2rpn_case14_sandbox")
    rows = _Rows(make_agent(grid, SUBMISSION).table.actions[:2])  # a short table: the space has better rows
    agent = SimpleNamespace(table=rows, do_nothing=grid.action_space({}),
                            screen=Screen.build(grid.action_space, rows, grid.parameters))  # fmt: skip
    space, _ = remedies.topology_space(grid.action_space, grid.n_sub, 10**6, 10000)  # case14's whole space
    screen = Screen.build(grid.action_space, space, grid.parameters)
    obs = grid.reset(seed=0, options={"time serie id": 0})
    opponent = SimpleNamespace(lines=np.arange(8))  # case14 has no opponent: eight of its lines stand in
    dn = agent.screen.score(obs, [agent.do_nothing], contingencies=list(range(8))).contingency_risk[0]
    rho = float(np.median(dn))  # some lines hard, some not
    expected = []
    for line in range(8):  # one line at a time, as before the batching
        table = agent.screen.score(obs, rows.actions, list(range(len(rows))), contingencies=[line])
        best = min(dn[line], remedies.finite(table.contingency_risk[:, 0]).min())
        if dn[line] < rho or best < rho:
            continue
        found = screen.score(obs, space, list(range(len(space))), contingencies=[line])
        risk = remedies.finite(found.contingency_risk[:, 0])
        better = [i for i in np.argsort(risk, kind="stable")[:10] if risk[i] < best - remedies.MARGIN]
        expected.append((line, round(best, 5), {str(i): round(float(risk[i]), 5) for i in better}))
    assert 1 < len(expected) < 8 and any(better for _, _, better in expected)
    found = remedies.look(obs, agent, screen, space, opponent, rho, top=10)
    assert [(r["line"], r["table_best"], r["better"]) for r in found] == expected


def test_install_appends_new_topologies_ranked_after_the_policys_and_records_them(tmp_path):
    grid = env(TRACK1)
    folder = tmp_path / "submission"
    shutil.copytree(SUBMISSION, folder, ignore=shutil.ignore_patterns("__pycache__"))
    model = folder / "models" / TRACK1
    before = make_agent(grid, folder)
    n = len(before.table)
    pocket = grid.action_space(POCKET)
    space = [before.table[3], pocket]  # the first is a table row already: not appended again
    rows = remedies.install(model, [(0, 0.5, 4), (1, 0.3, 2)], space, grid, {"command": "test", "data": {}})
    assert rows == [n]
    after = make_agent(grid, folder)
    assert len(after.table) == n + 1
    assert remedies.topology_key(after.table[n]) == remedies.topology_key(pocket)
    obs = grid.reset(seed=0, options={"time serie id": 0})
    old, new = before.policy.scores(obs), after.policy.scores(obs)
    assert np.array_equal(old, new[:n])  # the policy's ranking of the table is unchanged
    ranking = top_k(new, n + 1)
    assert np.array_equal(ranking[:n], top_k(old, n)) and ranking[-1] == n  # the remedy comes after every row
    table = json.loads((model / "actions.json").read_text())
    assert table["meta"]["remedies"][-1] == {"row": n, "gain": 0.3, "hard_losses": 2}  # after the shipped ones
    stage = json.loads((model / "MANIFEST.json").read_text())["remedies"]
    assert stage["rows"] == [{"row": n, "gain": 0.3, "hard_losses": 2}] and stage["command"] == "test"
    assert stage["files"] == {name: sha256(model / name) for name in ("actions.json", "weights.npz")}
    files = {name: (model / name).read_bytes() for name in ("actions.json", "weights.npz", "MANIFEST.json")}
    assert remedies.install(model, [(1, 0.3, 2)], space, grid, {"command": "again", "data": {}}) == []
    assert files == {name: (model / name).read_bytes() for name in files}  # installed already: nothing changes


@pytest.mark.parametrize("seed", [0, 99, 100, 9999])
def test_cli_refuses_non_training_seeds(seed, tmp_path, capsys):
    with pytest.raises(SystemExit):
        remedies.main(["--seed", str(seed), "--out", str(tmp_path / "out")])
    assert "not a training seed" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_grid_without_an_attacking_opponent(tmp_path, monkeypatch):
    monkeypatch.setattr(remedies, "make_env", env)  # the cached env
    with pytest.raises(SystemExit, match="no attacking opponent"):
        remedies.main(["--env", "l2rpn_case14_sandbox", "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()


def test_cli_refuses_to_resume_a_folder_built_with_other_settings(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "states.jsonl").write_text(json.dumps(hard(1.2, {})) + "\n")
    settings = {"env": TRACK1, "seed": 10200, "every": 12, "max_steps": -1, "rho": 1.0, "sample": 8000}
    (out / "build.json").write_text(json.dumps({"command": "earlier", "settings": settings}))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(remedies, "make_env", lambda name: pytest.fail("the settings are checked first"))
    with pytest.raises(SystemExit, match=r"other settings: every 12 \(now 6\)"):
        remedies.main(["--seed", "10200", "--every", "6", "--out", str(out)])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing lost
