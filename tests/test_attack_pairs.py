"""benchmarks/attack_pairs.py: --lost, the attack that ended each lost episode, screened before and after it; --space,
the whole topology space beside the table; --lines, lines switched off."""

import json
import shutil

import numpy as np
import pytest
from helpers import SUBMISSION, env

from benchmarks.attack_pairs import line_step, lost_episodes, main, space_step
from submission.loader import make_agent
from submission.screen import Screen
from training import configure


def _episodes(path, episodes):
    path.write_text(json.dumps({"episodes": episodes}))
    return path


def test_lost_episodes_are_those_that_ended_early_and_a_bad_file_is_named(tmp_path):
    good = _episodes(tmp_path / "a.json", [
        {"seed": 7, "scenario": 1, "steps": 24, "total_steps": 864, "do_nothing_steps": 21},
        {"seed": 2, "scenario": 0, "steps": 864, "total_steps": 864, "do_nothing_steps": 687},
    ])  # fmt: skip
    assert [e["seed"] for e in lost_episodes([good])] == [7]
    bad = tmp_path / "b.json"
    bad.write_text("[1, 2]")
    with pytest.raises(SystemExit, match="b.json: not an evaluate.py --json file"):
        lost_episodes([bad])


def test_lost_finds_the_attack_and_screens_both_sides_of_it(tmp_path, capsys):
    # february seed 7 of track 1, played by the one-step agent (the guard off): attacked on 62_63_160 at step 18,
    # lost at step 24 (docs/results.md; the shipped agent, with the guard, lasts to the end)
    one_step = tmp_path / "submission"
    shutil.copytree(SUBMISSION, one_step, ignore=shutil.ignore_patterns("__pycache__"))
    model = one_step / "models" / "l2rpn_neurips_2020_track1"
    assert configure.main(["--model-dir", str(model), "--unset", "guard_limit", "--why", "test"]) == 0
    path = _episodes(tmp_path / "lost.json", [
        {"seed": 7, "scenario": 1, "steps": 24, "total_steps": 864, "do_nothing_steps": 21},
    ])  # fmt: skip
    main(["--lost", str(path), "--firsts", "2", "--submission", str(one_step)])
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| 7 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "24 (21)" and cells[3] == "62_63_160 (18)"
    prepared, after = ([float(x) for x in c.split(",")] for c in cells[4:6])
    assert prepared[0] > 1.5 and after[0] > 1.5  # do-nothing under the attack
    assert all(x[2] <= x[1] < x[0] for x in (prepared, after))  # here a second substation helps a little


def test_the_whole_space_is_no_worse_than_the_table_on_any_substation():
    # case14: every substation's whole unitary space, against the table's own topologies screened the same way
    grid = env("l2rpn_case14_sandbox")
    agent = make_agent(grid, SUBMISSION)
    obs = grid.reset(seed=0, options={"time serie id": 0})
    found = space_step(grid, obs, None, 0.95, 10**6)
    values = [value for _, value in found]
    assert values == sorted(values) and len({sub for sub, _ in found}) == len(found)
    best = dict(found)
    screen = Screen.build(grid.action_space, agent.table.actions, grid.parameters)  # case14 ships the screen off
    table = screen.score(obs, agent.table.actions, list(range(len(agent.table)))).risk
    for sub, value in zip(agent.table.sub_ids, table, strict=True):
        assert value >= best[int(sub)] - 1e-9


def test_lines_switched_off_are_screened_as_simulate_plays_them():
    grid = env("l2rpn_case14_sandbox")
    agent = make_agent(grid, SUBMISSION)
    agent.screen = Screen.build(grid.action_space, agent.table.actions, grid.parameters)  # case14 ships it off
    obs = grid.reset(seed=0, options={"time serie id": 0})
    singles, with_row = line_step(agent, grid, obs, None, 0.95, 3)
    assert len(singles) == int(obs.line_status.sum()) and len(with_row) == 3
    assert [v for _, v in singles] == sorted(v for _, v in singles)
    for name, value in singles[:3]:  # the best, where a power flow converges, as obs.simulate plays them
        line = int(np.flatnonzero(grid.name_line == name)[0])
        simulated, _, done, _ = obs.simulate(grid.action_space({"set_line_status": [(line, -1)]}))
        assert not done and simulated.rho.max() == pytest.approx(value, abs=1e-3)
    assert all(" off + table:" in label for label, _ in with_row)
