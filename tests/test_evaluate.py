"""End-to-end tests of evaluate.py on grid2op's bundled l2rpn_case14_sandbox (short episodes)."""

from __future__ import annotations

import json
import sys
import zipfile
from pathlib import Path

import grid2op
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import evaluate  # noqa: E402

ENV = "l2rpn_case14_sandbox"
BUNDLED = Path(grid2op.__file__).parent / "data" / ENV
HAS_MODEL = (REPO / "submission" / "models" / ENV / "config.json").is_file()
FAKE_SUBMISSION = '''"""A do-nothing submission with the Codalab entry point."""
from grid2op.Agent import DoNothingAgent


def make_agent(env, this_directory_path):
    return DoNothingAgent(env.action_space)
'''


def statistics_folders() -> list[str]:
    return sorted(p.name for p in BUNDLED.iterdir() if p.name.startswith("_statistics"))


@pytest.fixture(scope="module")
def fake_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A zip laid out like the upload: root ``metadata`` and a ``submission/`` package."""
    path = tmp_path_factory.mktemp("fake") / "fake.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("metadata", "description: do-nothing\n")
        archive.writestr("submission/__init__.py", FAKE_SUBMISSION)
    return path


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One CLI run of the repository's submission, 2 seeds x 20 steps, with --json and --plot."""
    if not HAS_MODEL:
        pytest.skip(f"submission/models/{ENV} not built yet")
    out = tmp_path_factory.mktemp("run")
    before = statistics_folders()
    argv = ["--env", ENV, "--seeds", "0", "1", "--max-step", "20"]
    rc = evaluate.main([*argv, "--json", str(out / "r.json"), "--plot", str(out / "r.png")])
    return {"rc": rc, "out": out, "before": before, "after": statistics_folders()}


def test_json_has_every_promised_field(shipped_run: dict) -> None:
    assert shipped_run["rc"] == 0
    report = json.loads((shipped_run["out"] / "r.json").read_text())
    assert report["env"] == ENV and report["mix"] is None and report["seeds"] == [0, 1]
    assert Path(report["submission"]) == REPO / "submission"
    assert [e["seed"] for e in report["episodes"]] == [0, 1]
    for e in report["episodes"]:
        assert isinstance(e["scenario"], str) and e["scenario"]
        assert isinstance(e["score"], float) and -100.0 <= e["score"] <= 100.0
        assert isinstance(e["steps"], int) and 0 <= e["steps"] <= e["total_steps"] == 20
        assert isinstance(e["do_nothing_steps"], int) and 0 <= e["do_nothing_steps"] <= 20
        assert e["simulate_per_step"] >= 0.0 and isinstance(e["n_simulate"], int)
        assert 0.0 <= e["act_p50_ms"] <= e["act_p99_ms"] <= e["act_max_ms"]
        # the SAS agent counts its own fallbacks, exceptions and screened rows
        assert isinstance(e["n_fallbacks"], int) and isinstance(e["n_exceptions"], int)
        assert isinstance(e["budget_spent_steps"], int) and 0 <= e["budget_spent_steps"] <= e["steps"]
        assert e["screened_per_step"] >= 0.0 and e["logs"] is None and "game_over" not in e
        assert 1 <= e["max_simulate_step"] <= e["n_simulate"] and 0 <= e["max_screened_step"]
    summary = report["summary"]
    assert summary["mean_steps"] == pytest.approx(sum(e["steps"] for e in report["episodes"]) / 2)
    assert summary["do_nothing"]["simulate_per_step"] == 0.0
    for key in ("mean_score", "mean_steps", "mean_do_nothing_steps", "mean_screened_per_step"):
        assert isinstance(summary[key], float)
    assert summary["total_fallbacks"] == sum(e["n_fallbacks"] for e in report["episodes"])
    assert summary["total_budget_spent_steps"] == sum(e["budget_spent_steps"] for e in report["episodes"])


def test_plot_is_written(shipped_run: dict) -> None:
    png = shipped_run["out"] / "r.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bundled_env_folder_is_not_modified(shipped_run: dict) -> None:
    assert shipped_run["after"] == shipped_run["before"] == []


def test_without_json_the_table_is_printed_and_the_run_succeeds(
    fake_zip: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """README's command writes no file: the table is the output, and the exit status is 0."""
    assert evaluate.main(["--submission", str(fake_zip), "--env", ENV, "--seeds", "0", "--max-step", "3"]) == 0
    assert "do-nothing: score 0 by definition" in capsys.readouterr().out
    assert statistics_folders() == []


def test_zip_submission_and_more_seeds_than_scenarios(fake_zip: Path, tmp_path: Path) -> None:
    """4 seeds on 3 scenarios: scored in rounds, episode i plays scenario i mod 3, do-nothing matches itself."""
    out = tmp_path / "r.json"
    rc = evaluate.main(
        ["--submission", str(fake_zip), "--env", ENV, "--seeds", "0-3", "--max-step", "5", "--json", str(out)]
    )
    assert rc == 0
    episodes = json.loads(out.read_text())["episodes"]
    assert [e["scenario"] for e in episodes] == ["0000", "0001", "0002", "0000"]
    assert [e["seed"] for e in episodes] == [0, 1, 2, 3]
    for e in episodes:
        assert e["score"] == pytest.approx(0.0) and e["steps"] == e["do_nothing_steps"] == 5
        assert e["simulate_per_step"] == 0.0
        # grid2op's DoNothingAgent keeps no counters: reported as unknown, not as 0
        assert e["n_fallbacks"] is e["n_exceptions"] is e["screened_per_step"] is None
    assert statistics_folders() == []


def test_several_submissions_score_as_each_alone_against_one_baseline(fake_zip: Path, tmp_path: Path) -> None:
    """The shipped submission and the do-nothing zip in one run: each report is what its own run writes."""
    if not HAS_MODEL:
        pytest.skip(f"submission/models/{ENV} not built yet")
    argv = ["--env", ENV, "--seeds", "0", "1", "--max-step", "10"]
    shipped, fake = str(REPO / "submission"), str(fake_zip)
    together = [tmp_path / "shipped.json", tmp_path / "fake.json"]
    assert evaluate.main([*argv, "--submission", shipped, fake, "--json", *map(str, together)]) == 0
    alone = {}
    for name, submission in (("shipped", shipped), ("fake", fake)):
        alone[name] = tmp_path / f"{name}_alone.json"
        assert evaluate.main([*argv, "--submission", submission, "--json", str(alone[name])]) == 0
    timing = ("act_p50_ms", "act_p99_ms", "act_max_ms", "do_nothing_act_ms", "mean_ms", "wall")
    for out, name in zip(together, ("shipped", "fake"), strict=True):
        pair, own = json.loads(out.read_text()), json.loads(alone[name].read_text())
        assert pair["submission"] == own["submission"]
        for a, b in zip(pair["episodes"], own["episodes"], strict=True):
            same = [key for key in a if not any(t in key for t in timing)]
            assert {key: a[key] for key in same} == {key: b[key] for key in same}
    assert statistics_folders() == []


@pytest.mark.parametrize("seeds", [["100"], ["99-101"], ["9999"]])
def test_reserved_seeds_are_refused(seeds: list[str], capsys: pytest.CaptureFixture) -> None:
    assert evaluate.main(["--env", ENV, "--seeds", *seeds]) == 2
    err = capsys.readouterr().err
    assert "reserved" in err and "Traceback" not in err


def test_seed_parsing() -> None:
    assert evaluate.parse_seeds(["0-2", "5", "7,8"]) == [0, 1, 2, 5, 7, 8]
    for bad in (["x"], ["3-1"], ["1.5"]):
        with pytest.raises(evaluate.UserError):
            evaluate.parse_seeds(bad)


def test_training_seeds_warn(capsys: pytest.CaptureFixture) -> None:
    assert evaluate.parse_seeds(["10000"]) == [10000]
    assert "training/validation" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--env", "no_such_env"], "unknown dataset"),
        (["--env", ENV, "--submission", "/nonexistent/submission"], "no submission package"),
        (["--env", ENV, "--mix", "x1"], "not a multi-mix"),
        (["--env", ENV, "--max-step", "0"], "--max-step"),
        (["--env", ENV, "--slow-clock", "0.5"], "--slow-clock"),
        (["--env", ENV, "--json", "a.json", "b.json"], "one per submission"),
        (["--env", ENV, "--submission", str(REPO / "submission"), str(REPO), "--logs", "x"], "for one submission"),
        (["--env", ENV, "--submission", str(REPO / "submission"), str(REPO), "--plot", "x.png"], "for one submission"),
    ],
)
def test_user_errors_are_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_help_explains_every_flag(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        evaluate.main(["--help"])
    out = capsys.readouterr().out
    for flag in (
        "--submission",
        "--env",
        "--mix",
        "--seeds",
        "--max-step",
        "--json",
        "--plot",
        "--logs",
        "--k",
        "--slow-clock",
    ):
        assert flag in out


def test_baselines_style_evaluate(fake_zip: Path, tmp_path: Path) -> None:
    env = evaluate.make_env(ENV, test=True)
    try:
        results = evaluate.evaluate(env, load_path=str(fake_zip), logs_path=str(tmp_path), nb_episode=1, max_steps=5)
    finally:
        env.close()
    assert len(results) == 1 and results[0][3] == 5
    assert any(p.is_dir() for p in tmp_path.iterdir())


def test_a_slowed_clock_runs_fast_inside_and_is_put_back() -> None:
    """--slow-clock F: the agent's time budget reads a clock F times fast, restored afterwards."""
    import time

    from evaluation.cli import slowed_clock

    real = time.perf_counter
    with slowed_clock(10.0):
        a, b = time.perf_counter(), real()
        time.sleep(0.02)
        slowed, elapsed = time.perf_counter() - a, real() - b
    assert time.perf_counter is real and slowed == pytest.approx(10.0 * elapsed, rel=0.05)
