"""benchmarks/same_attacks.py: an opponent that attacks a given schedule, and the agent against do-nothing under it."""

import json
import shutil

import pytest
from grid2op.Agent import DoNothingAgent
from helpers import SUBMISSION, env

from benchmarks.attack_pairs import attacks
from benchmarks.same_attacks import main, scheduled_env, shorter_episodes, under
from training import configure

TRACK1 = "l2rpn_neurips_2020_track1"


@pytest.fixture(scope="module")
def forced():
    return scheduled_env(TRACK1, env(TRACK1))


def test_the_scheduled_opponent_attacks_its_schedule_and_nothing_else(forced):
    do_nothing = DoNothingAgent(forced.action_space)
    line = forced.name_line.tolist().index("48_50_136")
    forced._oppSpace.opponent.schedule = {5: "48_50_136"}
    obs = forced.reset(seed=0, options={"time serie id": 0})
    for step in range(1, 7):
        obs, *_ = forced.step(do_nothing.act(obs, 0.0, False))
        assert bool(obs.line_status[line]) == (step < 5), step
    duration = int(env(TRACK1)._opponent_attack_duration)
    assert obs.time_before_cooldown_line[line] >= duration - 2  # out for the real opponent's duration
    # a whole august episode: the attacks seen are the schedule's (under() raises otherwise), none when it is empty
    assert under(forced, do_nothing, 0, 0, [(5, "48_50_136"), (300, "62_63_160")]) > 300
    forced._oppSpace.opponent.schedule = {}
    end, seen = attacks(forced, do_nothing, 0, 0)
    assert seen == [] and end > 0


def test_do_nothing_under_its_own_attacks_ends_where_the_real_opponent_ends_it(forced):
    # february seed 7: the real opponent attacks 62_63_160 at step 18 and do-nothing ends at step 21 (docs/results.md)
    real = env(TRACK1)
    do_nothing = DoNothingAgent(real.action_space)
    end, schedule = attacks(real, do_nothing, 7, 1)
    assert schedule and schedule[0][1] == "62_63_160"
    assert under(forced, do_nothing, 7, 1, schedule) == end


def test_shorter_episodes_are_those_before_do_nothing_and_a_bad_file_is_named(tmp_path):
    good = tmp_path / "a.json"
    good.write_text(json.dumps({"episodes": [
        {"seed": 7, "scenario": 1, "steps": 24, "total_steps": 864, "do_nothing_steps": 21},
        {"seed": 8, "scenario": 1, "steps": 20, "total_steps": 864, "do_nothing_steps": 21},
    ]}))  # fmt: skip
    assert [e["seed"] for e in shorter_episodes([good])] == [8]
    bad = tmp_path / "b.json"
    bad.write_text("{}")
    with pytest.raises(SystemExit, match="b.json: not an evaluate.py --json file"):
        shorter_episodes([bad])


def test_an_env_without_an_attacking_opponent_is_refused():
    with pytest.raises(SystemExit, match="attacks no lines"):
        scheduled_env("l2rpn_case14_sandbox", env("l2rpn_case14_sandbox"))


@pytest.mark.slow
def test_main_prints_the_four_replays(tmp_path, capsys):
    # the one-step agent (the guard off) on february seed 7: lost at step 24 after the attack at 18, do-nothing at 21
    one_step = tmp_path / "submission"
    shutil.copytree(SUBMISSION, one_step, ignore=shutil.ignore_patterns("__pycache__"))
    model = one_step / "models" / TRACK1
    assert configure.main(["--model-dir", str(model), "--unset", "guard_limit", "--why", "test"]) == 0
    main(["--seed", "7", "--scenario", "1", "--submission", str(one_step)])
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("| 7 |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2].startswith("24: 62_63_160 (18)") and cells[3].startswith("21: 62_63_160 (18)")
    assert int(cells[4]) == 21 and int(cells[5]) == 24  # the same attack both ways: the same ends
    assert "episodes; the agent ends before do-nothing under the agent's attacks in" in out
