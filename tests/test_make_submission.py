"""make_submission.py: the zip's layout, the size limit, and verification from a fresh, isolated process."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import make_submission as ms  # conftest.py puts the repo root on sys.path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "make_submission.py"
CASE14 = "l2rpn_case14_sandbox"


def run_cli(*args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def copy_package(dst: Path) -> Path:
    """This repository's submission/ with its case-14 model only, plus files that must not ship."""
    shutil.copytree(ROOT / "submission", dst, ignore=shutil.ignore_patterns("__pycache__"))
    for model in (dst / "models").iterdir():
        if model.name != CASE14:
            shutil.rmtree(model)
    (dst / "__pycache__").mkdir()
    (dst / "__pycache__" / "agent.cpython-311.pyc").write_bytes(b"\0" * 16)
    (dst / "models" / CASE14 / "stale.pyc").write_bytes(b"\0" * 16)
    (dst / ".DS_Store").write_bytes(b"\0")
    return dst


@pytest.fixture(scope="module")
def has_case14() -> None:
    if not (ROOT / "submission" / "models" / CASE14 / "config.json").is_file():
        pytest.fail(f"submission/models/{CASE14}/config.json is missing: the shipped submission needs a case-14 model")


def test_shipped_zip_layout_and_fresh_import(tmp_path: Path, has_case14: None) -> None:
    out, summary = tmp_path / "sub.zip", tmp_path / "summary.json"
    proc = run_cli("--no-score", "--env", CASE14, "--output", str(out), "--json", str(summary))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{CASE14}" in proc.stdout and "ok" in proc.stdout

    names = zipfile.ZipFile(out).namelist()
    assert "metadata" in names
    assert "submission/__init__.py" in names and "submission/loader.py" in names
    assert f"submission/models/{CASE14}/config.json" in names
    assert f"submission/models/{CASE14}/actions.json" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    assert all(n == "metadata" or n.startswith("submission/") for n in names)
    assert zipfile.ZipFile(out).read("metadata").decode().startswith("description: ")
    assert out.stat().st_size < ms.MAX_ZIP_BYTES

    report = json.loads(summary.read_text())
    assert report["size_bytes"] == out.stat().st_size and report["score"] is None
    assert [(r["env"], r["ok"], r["steps"]) for r in report["verified"]] == [(CASE14, True, 5)]


def test_excludes_caches_and_ignores_the_callers_pythonpath(tmp_path: Path, has_case14: None) -> None:
    """Even with the repo on the caller's PYTHONPATH and as cwd, the child imports the unzipped copy."""
    source = copy_package(tmp_path / "pkg")
    out = tmp_path / "sub.zip"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = run_cli("--no-score", "--source", str(source), "--output", str(out), cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = zipfile.ZipFile(out).namelist()
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or "/." in n]
    shipped = {f"submission/{p.relative_to(source).as_posix()}" for p in source.rglob("*.py")} - {
        n for n in names if "__pycache__" in n
    }
    assert shipped <= set(names)
    assert "verifying in a fresh process" in proc.stdout


def test_broken_submission_fails_with_the_reason(tmp_path: Path, has_case14: None) -> None:
    source = copy_package(tmp_path / "pkg")
    (source / "loader.py").write_text("def make_agent(env, path):\n    raise RuntimeError('boom from the agent')\n")
    proc = run_cli("--no-score", "--source", str(source), "--output", str(tmp_path / "sub.zip"))
    assert proc.returncode == 1
    assert "verification failed" in proc.stderr and "boom from the agent" in proc.stderr


def test_an_agent_that_falls_back_fails_the_verification(tmp_path: Path, has_case14: None) -> None:
    source = copy_package(tmp_path / "pkg")
    with (source / "rules.py").open("a") as f:  # every act() now raises inside the agent and falls back
        f.write("\n\ndef maintenance_stress(*args, **kwargs):\n    raise RuntimeError('boom inside act')\n")
    proc = run_cli("--no-score", "--source", str(source), "--output", str(tmp_path / "sub.zip"), "--env",
                   "l2rpn_case14_sandbox")  # fmt: skip
    assert proc.returncode == 1
    assert "fell back 5 times" in proc.stderr and "boom inside act" in proc.stderr


def test_refuses_a_zip_over_the_limit(tmp_path: Path) -> None:
    source = tmp_path / "pkg"
    source.mkdir()
    (source / "__init__.py").write_text("")
    (source / "weights.npz").write_bytes(os.urandom(64 * 1024))  # random bytes do not compress
    out = tmp_path / "sub.zip"
    with pytest.raises(ms.SubmissionError, match="over Codalab's limit"):
        ms.build_zip(source, out, max_bytes=32 * 1024)
    assert not out.exists()


def test_unknown_or_unsupported_env_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    source = tmp_path / "pkg"
    (source / "models" / "m").mkdir(parents=True)
    (source / "__init__.py").write_text("")
    (source / "models" / "m" / "config.json").write_text(json.dumps({"env_name": CASE14}))
    assert ms.main(["--source", str(source), "--output", str(tmp_path / "z.zip"), "--env", "nope"]) == 1
    assert "unknown env 'nope'" in capsys.readouterr().err
    assert ms.main(["--source", str(source), "--output", str(tmp_path / "z.zip"), "--env", ms.SCORE_ENV]) == 1
    assert f"no model for {ms.SCORE_ENV}" in capsys.readouterr().err


def test_track2_expands_to_its_mixes() -> None:
    assert ms.expand_env(ms.TRACK2) == [f"{ms.TRACK2}/x1", f"{ms.TRACK2}/x2.5"]
    assert ms.expand_env(f"{ms.TRACK2}/x1") == [f"{ms.TRACK2}/x1"]
    with pytest.raises(ms.SubmissionError, match="unknown mix"):
        ms.expand_env(f"{ms.TRACK2}/x9")


def test_help_explains_every_flag() -> None:
    proc = run_cli("--help")
    assert proc.returncode == 0
    for flag in ("--output", "--source", "--no-score", "--env", "--seeds", "--max-step", "--verify-steps", "--json"):
        assert flag in proc.stdout
