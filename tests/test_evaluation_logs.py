"""evaluate.py --logs: grid2op episode logs, the agent's per-step record and the timeline pictures.

The SAS agent runs on its case14 model with ``rho_threshold`` 0, so that it searches at every step; the game-over
cause is checked on track 1's february scenario, where do-nothing is lost at step 21 after an attack.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from grid2op.Episode import EpisodeData

import evaluate
from evaluation.recording import COUNTERS, episode_stats, jsonable, write_steps

REPO = Path(__file__).resolve().parents[1]
ENV = "l2rpn_case14_sandbox"
TRACK1 = "l2rpn_neurips_2020_track1"
HAS_MODEL = (REPO / "submission" / "models" / ENV / "config.json").is_file()
KINDS = {"do-nothing", "table", "reconnect", "revert", "redispatch", "fallback"}
ACTING_SUBMISSION = f'''"""The repository's SAS agent on its case14 model, acting at every step."""
from pathlib import Path

from submission.loader import find_model, load_agent

ROOT = Path({str(REPO / "submission")!r})


def make_agent(env, this_directory_path):
    return load_agent(env.action_space, find_model(env.action_space, ROOT), overrides={{"rho_threshold": 0.0}})
'''
DO_NOTHING = """from grid2op.Agent import DoNothingAgent


def make_agent(env, this_directory_path):
    return DoNothingAgent(env.action_space)
"""


def run_cli(tmp: Path, source: str, argv: list[str]) -> dict:
    """One evaluate.py run of the package ``source`` with --logs and --json; returns the report."""
    package = tmp / "submission"
    package.mkdir()
    (package / "__init__.py").write_text(source)
    assert (
        evaluate.main(["--submission", str(package), *argv, "--logs", str(tmp / "logs"), "--json", str(tmp / "r.json")])
        == 0
    )
    return json.loads((tmp / "r.json").read_text())


@pytest.fixture(scope="module")
def acting_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    if not HAS_MODEL:
        pytest.skip(f"submission/models/{ENV} not built yet")
    return run_cli(
        tmp_path_factory.mktemp("acting"), ACTING_SUBMISSION, ["--env", ENV, "--seeds", "0", "--max-step", "5"]
    )


@pytest.fixture(scope="module")
def lost_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Do-nothing on track 1, seeds 6 and 7: august (cut at 30 steps) and february (lost at step 21)."""
    return run_cli(
        tmp_path_factory.mktemp("lost"), DO_NOTHING, ["--env", TRACK1, "--seeds", "6", "7", "--max-step", "30"]
    )


def test_logs_read_back_with_episode_data(acting_run: dict) -> None:
    """Both agents' episodes load with grid2op's own reader and last as long as the scores say."""
    for episode in acting_run["episodes"]:
        folder = Path(episode["logs"])
        assert folder == Path(acting_run["logs"]) / f"seed_{episode['seed']}"
        assert sorted(p.name for p in folder.iterdir()) == [
            "agent_steps.json",
            "do-nothing",
            "submission",
            "timeline.png",
        ]
        for agent, steps in (("submission", episode["steps"]), ("do-nothing", episode["do_nothing_steps"])):
            data = EpisodeData.from_disk(str(folder / agent), episode["scenario"])
            assert int(data.meta["nb_timestep_played"]) == steps == 5
            assert int(data.meta["env_seed"]) == episode["seed"]
            assert len(data.actions) == steps and len(data.observations) == steps + 1


def test_do_nothing_logs_match_the_scored_baseline(lost_run: dict) -> None:
    """The do-nothing episodes replayed for the logs end where ScoreL2RPN2020's own do-nothing ended."""
    for episode in lost_run["episodes"]:
        data = EpisodeData.from_disk(str(Path(episode["logs"]) / "do-nothing"), episode["scenario"])
        assert int(data.meta["nb_timestep_played"]) == episode["do_nothing_steps"] == episode["steps"]


def test_timeline_pictures_are_written(acting_run: dict, lost_run: dict) -> None:
    for episode in acting_run["episodes"] + lost_run["episodes"]:
        png = Path(episode["logs"]) / "timeline.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 20_000  # three panels with axes and text, not an empty canvas


def test_step_records_add_up_to_the_counted_simulate_calls(acting_run: dict) -> None:
    for episode in acting_run["episodes"]:
        record = json.loads((Path(episode["logs"]) / "agent_steps.json").read_text())
        rows = record["step_records"]
        assert [r["step"] for r in rows] == list(range(episode["steps"]))
        assert sum(r["n_simulate"] for r in rows) == record["counters"]["n_simulate"] == episode["n_simulate"]
        assert episode["n_simulate"] == pytest.approx(episode["simulate_per_step"] * episode["steps"])
        assert max(r["n_simulate"] for r in rows) > 1, "rho_threshold 0 should make the agent search"
        assert {r["kind"] for r in rows} <= KINDS
        assert all(isinstance(r["label"], str) and r["wall_ms"] >= 0.0 for r in rows)
        for key in ("n_fallbacks", "n_exceptions"):
            assert episode[key] == record["counters"][key] and isinstance(episode[key], int)
        assert episode["screened_per_step"] == pytest.approx(record["counters"]["n_screened"] / episode["steps"])
        assert episode["game_over"] is None  # 5 steps of case14 are survived


def test_game_over_cause_is_read_from_the_logs(lost_run: dict) -> None:
    august, february = lost_run["episodes"]
    assert august["steps"] == 30 and august["game_over"] is None
    over = february["game_over"]
    assert february["steps"] == over["step"] == 21
    # the attack on 62_63_160 at step 18 leaves 9 lines overloaded; after 3 steps over they trip together
    assert len(over["tripped"]) == 9 and "48_49_135" in over["tripped"]
    assert over["cause"].startswith("game over at step 21: 9 line(s) tripped by overflow")
    assert "under attack: 62_63_160" in over["cause"] and "3 steps over" in over["cause"]


def test_agent_without_a_record_still_gets_its_steps(lost_run: dict) -> None:
    """Do-nothing keeps no record: each row holds the step and its wall time, the counters are None."""
    record = json.loads((Path(lost_run["episodes"][1]["logs"]) / "agent_steps.json").read_text())
    assert record["counters"] == dict.fromkeys(("n_simulate", "n_screened", "n_fallbacks", "n_exceptions"))
    assert [set(r) for r in record["step_records"]] == [{"step", "wall_ms"}] * 21
    assert lost_run["episodes"][1]["n_fallbacks"] is None and lost_run["summary"]["total_fallbacks"] is None
    assert lost_run["episodes"][1]["budget_spent_steps"] is None  # nor says whether its budget ran out


def test_steps_whose_budget_ran_out_are_counted():
    """What the agent's step records say: the steps whose search its budget (simulate calls or act() time) stopped
    early; None for an agent that does not say."""
    episode = {"act_seconds": [0.001, 1.2, 0.002], "counters": dict.fromkeys(COUNTERS, 0), "first_traceback": None}
    episode["steps"] = [{"step": 0, "budget_spent": False}, {"step": 1, "budget_spent": True}, {"step": 2}]
    assert episode_stats(episode, 0)["budget_spent_steps"] == 1
    episode["steps"] = [{"step": t, "wall_ms": 1.0} for t in range(3)]
    assert episode_stats(episode, 0)["budget_spent_steps"] is None


def test_step_file_is_strict_json(tmp_path: Path) -> None:
    """A predicted game over (infinite risk) is written as null: the file parses without NaN/Infinity."""
    rows = [{"step": 0, "risk_after": None}, {"step": 1, "risk_after": 0.5}]
    write_steps(
        tmp_path / "s.json", {"seed": 3}, {"counters": {"n_simulate": 2}, "first_traceback": None, "steps": rows}
    )
    text = (tmp_path / "s.json").read_text()
    loaded = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert loaded == {"seed": 3, "counters": {"n_simulate": 2}, "first_traceback": None, "step_records": rows}
    assert '  {"step": 1, "risk_after": 0.5}' in text.splitlines()  # one line per step


def test_recorded_values_become_plain_json() -> None:
    assert jsonable(math.inf) is None and jsonable(np.float64("nan")) is None
    assert jsonable(np.float32(0.5)) == 0.5 and type(jsonable(np.int64(3))) is int and jsonable("x") == "x"


def test_the_most_work_one_step_spent_is_reported():
    """The largest simulate calls and screened rows of one step (what a work budget must allow); None for an agent
    that does not say."""
    episode = {"act_seconds": [0.001, 0.2, 0.002], "counters": dict.fromkeys(COUNTERS, 0), "first_traceback": None}
    episode["steps"] = [
        {"step": 0, "n_simulate": 1, "n_screened": 10},
        {"step": 1, "n_simulate": 30, "n_screened": 450},
        {"step": 2, "n_simulate": 2, "n_screened": 600},
    ]
    stats = episode_stats(episode, 0)
    assert (stats["max_simulate_step"], stats["max_screened_step"]) == (30, 600)
    episode["steps"] = [{"step": t, "wall_ms": 1.0} for t in range(3)]
    assert episode_stats(episode, 0)["max_simulate_step"] is None
