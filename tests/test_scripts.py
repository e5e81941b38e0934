"""scripts/generate_weeks.sh and scripts/evaluate_weeks.sh, run with a stand-in interpreter ($PYTHON) that records
its arguments (and writes the --json files evaluate.py would): the commands each script issues, its resume and
its argument errors. Neither chronix2grid nor an evaluation runs here."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUB = """#!/usr/bin/env python3
import json, sys
from pathlib import Path
args = sys.argv[1:]
with open({calls!r}, "a") as out:
    out.write(json.dumps(args) + "\\n")
if "--json" in args:
    for name in args[args.index("--json") + 1:]:
        if name.startswith("--"):
            break
        Path(name).write_text("{{}}")
"""


@pytest.fixture
def stub(tmp_path: Path) -> tuple[Path, Path]:
    """(the stand-in interpreter, the file it appends each call's arguments to, one JSON list a line)."""
    calls = tmp_path / "calls.jsonl"
    python = tmp_path / "python"
    python.write_text(STUB.format(calls=str(calls)))
    python.chmod(0o755)
    return python, calls


def run(script: str, args: list[str], python: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(ROOT / "scripts" / script), *args],
        env={**os.environ, "PYTHON": str(python), **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


GRIDS = ["l2rpn_neurips_2020_track2/x1", "l2rpn_neurips_2020_track2/x2.5"]


def calls(path: Path) -> list[list[str]]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_generate_weeks_issues_each_sets_runs_and_refuses_an_unknown_set(stub: tuple[Path, Path]) -> None:
    python, log = stub
    done = run("generate_weeks.sh", ["validation3", "l2rpn_neurips_2020_track2/x1"], python)
    assert done.returncode == 0, done.stderr
    out = "data/weeks/l2rpn_neurips_2020_track2_x1_validation3"
    common = ["-m", "training.generate", "--env", "l2rpn_neurips_2020_track2/x1", "--seed", "22000"]
    assert calls(log) == [  # around 2012-02-29, which chronix2grid cannot dispatch: two runs into one folder
        [*common, "--start", "2012-01-04", "--weeks", "8", "--every", "7", "--out", out],
        [*common, "--start", "2012-03-07", "--weeks", "42", "--every", "7", "--out", out],
    ]
    log.unlink()
    done = run("generate_weeks.sh", ["all", "l2rpn_neurips_2020_track1"], python)
    assert done.returncode == 0, done.stderr
    made = [(c[c.index("--seed") + 1], c[c.index("--out") + 1]) for c in calls(log)]
    assert made == [  # validation first, then training
        ("20000", "data/weeks/l2rpn_neurips_2020_track1_validation"),
        ("10000", "data/weeks/l2rpn_neurips_2020_track1_train"),
    ]
    log.unlink()
    done = run("generate_weeks.sh", ["validation10", *GRIDS], python)
    assert done.returncode == 0, done.stderr
    made = [(c[c.index("--env") + 1], c[c.index("--start") + 1], c[c.index("--weeks") + 1]) for c in calls(log)]
    assert made == [  # a run named for one grid is made for that grid only: x2.5 skips 2012-06-30
        ("l2rpn_neurips_2020_track2/x1", "2012-01-07", "50"),
        ("l2rpn_neurips_2020_track2/x2.5", "2012-01-07", "25"),
        ("l2rpn_neurips_2020_track2/x2.5", "2012-07-07", "25"),
    ]
    log.unlink()
    done = run("generate_weeks.sh", ["validation99"], python)
    assert done.returncode == 2 and not calls(log)
    assert "unknown set 'validation99'" in done.stderr and "validation8" in done.stderr


def test_evaluate_weeks_plays_week_i_with_seed_start_plus_i_for_every_submission_and_resumes(
    stub: tuple[Path, Path], tmp_path: Path
) -> None:
    python, log = stub
    folder = tmp_path / "weeks"
    for week in ("2012-01-12_00", "2012-01-19_00", "2012-01-26_00"):
        (folder / "chronics" / week).mkdir(parents=True)
        (folder / "chronics" / week / "load_p.csv.bz2").write_text("")
    (folder / "config.py").write_text("")
    outs = [tmp_path / name for name in ("a", "b", "c")]
    against = {"AGAINST": "B C", "AGAINST_OUT": shlex.join(str(o) for o in outs[1:])}
    done = run("evaluate_weeks.sh", [str(folder), "27000", str(outs[0]), "0", "2"], python, SUBMISSION="A", **against)
    assert done.returncode == 0, done.stderr
    played = calls(log)
    assert [c[c.index("--seeds") + 1] for c in played] == ["27000", "27002"]
    first = played[0]
    assert first[first.index("--submission") + 1 : first.index("--env")] == ["A", "B", "C"]
    assert first[first.index("--json") + 1 :] == [str(o / "2012-01-12_00.json.tmp") for o in outs]
    assert all(sorted(p.name for p in o.glob("*.json")) == ["2012-01-12_00.json", "2012-01-26_00.json"] for o in outs)
    assert not (outs[0] / "envs" / "2012-01-12_00").exists()  # the one-week folder is removed once scored

    (outs[2] / "2012-01-26_00.json").unlink()  # one submission short: that week is played again, for all
    done = run("evaluate_weeks.sh", [str(folder), "27000", str(outs[0])], python, SUBMISSION="A", **against)
    assert done.returncode == 0, done.stderr
    assert [c[c.index("--seeds") + 1] for c in calls(log)[2:]] == ["27001", "27002"]

    done = run("evaluate_weeks.sh", [str(folder), "27000", str(outs[0])], python, AGAINST="B C", AGAINST_OUT="x")
    assert done.returncode == 2 and "AGAINST names 2 folder(s) and AGAINST_OUT 1" in done.stderr
