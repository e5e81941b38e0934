"""evaluation.same_attacks: a scheduled opponent makes exactly the given attacks, and a logged episode replays
exactly under its own attacks (track 1's august with seed 7, where do-nothing is lost at step 27)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from grid2op.Agent import DoNothingAgent

import evaluate
from evaluation import same_attacks
from evaluation.loading import import_submission
from submission.threat import Opponent
from training import scenarios

TRACK1 = "l2rpn_neurips_2020_track1"
DO_NOTHING = """from grid2op.Agent import DoNothingAgent


def make_agent(env, this_directory_path):
    return DoNothingAgent(env.action_space)
"""


def scheduled_env(schedule: list) -> object:
    return same_attacks.scheduled_env(TRACK1, scenarios.make_env(TRACK1).get_kwargs(), schedule)


def test_the_scheduled_attack_and_no_other_is_made() -> None:
    env = scheduled_env([(2, "48_50_136", 3)])  # a cut that overloads nothing: no line trips after it
    line = list(env.name_line).index("48_50_136")
    obs = env.reset(seed=0, options={"time serie id": 0})
    agent, status, attacked = DoNothingAgent(env.action_space), [obs.line_status.copy()], []
    for _ in range(8):
        obs, _, done, info = env.step(agent.act(obs, 0.0, False))
        assert not done
        status.append(obs.line_status.copy())
        attacked.append(
            np.flatnonzero(info["opponent_attack_line"]).tolist() if info["opponent_attack_line"] is not None else []
        )
    env.close()
    status = np.array(status)
    assert status[:3, line].all() and not status[3:, line].any()  # cut on the observation of step 2, kept out
    assert attacked == [[], [], [line], [line], [line], [], [], []]  # for exactly its duration
    assert status[:, np.arange(status.shape[1]) != line].all()  # nothing else went out


def test_the_replayed_submission_models_the_opponent_it_was_logged_against() -> None:
    folder = Path(__file__).resolve().parents[1] / "submission"
    logged, replay = scenarios.make_env(TRACK1), scheduled_env([(2, "48_50_136", 3)])
    try:
        module = import_submission(folder)
        built_in_replay = same_attacks.build_agent(module, replay, folder)
        agent = same_attacks.submission_maker(module, folder, logged)(replay)
        assert built_in_replay.watch is None  # the guard does not model a ScheduledOpponent
        assert agent.watch is not None and agent.watch.opponent.period == 288  # the logged env's opponent
    finally:
        logged.close()
        replay.close()


def test_an_unknown_line_is_named() -> None:
    with pytest.raises(Exception, match="no_such_line"):
        scheduled_env([(2, "no_such_line", 3)])


@pytest.mark.slow  # an evaluate.py run with logs, then four replays: ~25 s
def test_a_logged_episode_replays_exactly_under_its_own_attacks(tmp_path: Path) -> None:
    package = tmp_path / "submission"
    package.mkdir()
    (package / "__init__.py").write_text(DO_NOTHING)
    argv = ["--submission", str(package), "--env", TRACK1, "--seeds", "7", "--max-step", "30"]
    assert evaluate.main([*argv, "--logs", str(tmp_path / "logs"), "--json", str(tmp_path / "r.json")]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["episodes"][0]["steps"] == 27  # august, lost
    logs = tmp_path / "logs" / "seed_7"
    out = tmp_path / "same.json"
    rc = same_attacks.main(["--env", TRACK1, "--logs", str(logs), "--submission", str(package), "--max-step", "30",
                            "--json", str(out)])  # fmt: skip
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["attacks"]["submission"] == result["attacks"]["do-nothing"] == [[17, "62_63_160", 48]]
    for steps in result["players"].values():
        assert steps == {"logged": 27, "own_attacks": 27, "other_attacks": 27}
    # both players are do-nothing here: the same flows, the same odds for the attacked line, those the opponent
    # drew with on the observation of step 17 (the agent's own model of the draw, on a fresh do-nothing replay)
    [drawn] = result["odds"]
    assert (drawn["step"], drawn["line"]) == (17, "62_63_160")
    assert drawn["odds"]["submission"] == drawn["odds"]["do-nothing"]
    env = scenarios.make_env(TRACK1)
    obs = env.reset(seed=7, options={"time serie id": result["scenario"]})
    for _ in range(17):
        obs, *_ = env.step(env.action_space({}))
    lines, odds = Opponent.from_env(env).odds(obs)
    env.close()
    expected = odds[list(lines).index(list(obs.name_line).index("62_63_160"))]
    assert drawn["odds"]["do-nothing"] == pytest.approx(expected, abs=1e-4) and 0 < expected < 1
    # one draw at step 17, the same line on the same flows: the uniform number lies in that line's range
    interval = same_attacks.draw_interval(lines, odds, list(obs.name_line).index("62_63_160"))
    [draw] = result["draws"]
    assert draw["step"] == 17 and draw["lines"] == {"submission": "62_63_160", "do-nothing": "62_63_160"}
    assert draw["u"] == pytest.approx(list(interval), abs=1e-4) and interval[1] - interval[0] == pytest.approx(expected)


def test_the_draw_interval_holds_the_uniform_number_numpys_choice_draws_with() -> None:
    # grid2op's WeightedRandomOpponent draws with RandomState.choice(lines, p=odds): the same generator state gives
    # one uniform number, which lies in the interval of the line drawn, and in no other line's
    rng = np.random.default_rng(0)
    lines = np.array([3, 8, 1, 12, 5])
    for seed in range(50):
        odds = rng.random(lines.size) * (rng.random(lines.size) > 0.2)
        if odds.sum() == 0:
            continue
        odds /= odds.sum()
        drawn = np.random.RandomState(seed).choice(lines, p=odds)
        u = np.random.RandomState(seed).random_sample()
        holding = [line for line in lines if (i := same_attacks.draw_interval(lines, odds, line)) and i[0] <= u < i[1]]
        assert holding == [drawn]
    assert same_attacks.draw_interval(lines, np.zeros(lines.size), 3) is None
    assert same_attacks.draw_interval(lines, np.ones(lines.size) / lines.size, 99) is None


def test_a_folder_without_both_players_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert same_attacks.main(["--env", TRACK1, "--logs", str(tmp_path)]) == 2
    assert "not an evaluate.py --logs seed folder" in capsys.readouterr().err


def test_a_folder_without_a_seed_in_its_name_asks_for_one(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    logs = tmp_path / "episode"
    for who in same_attacks.PLAYERS:
        (logs / who).mkdir(parents=True)
    assert same_attacks.main(["--env", TRACK1, "--logs", str(logs)]) == 2
    assert "give --seed" in capsys.readouterr().err
