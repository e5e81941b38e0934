"""The evaluation image: build the Dockerfile and score the submission inside it (slow: minutes).

Uses ``../shared/tools/container-check.sh`` (podman, chroot isolation; installs podman the first time). The
image's CMD is overridden by a short scoring run so that the test stays within a few minutes once built.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHECK = ROOT.parent / "shared" / "tools" / "container-check.sh"
TRACK1 = "l2rpn_neurips_2020_track1"
CASE14 = "l2rpn_case14_sandbox"


def score_env() -> str:
    """Track 1, as the image's own CMD does, once the submission has a track-1 model; case 14 until then."""
    names = {json.loads(p.read_text()).get("env_name") for p in (ROOT / "submission" / "models").glob("*/config.json")}
    return TRACK1 if TRACK1 in names else CASE14


@pytest.mark.slow
def test_image_builds_and_scores_without_torch() -> None:
    if not CHECK.is_file():
        # CI has shared/ beside the clone: there a missing tool is a broken setup, not a reason to skip
        missing = f"{CHECK} not found: the container check tool is missing"
        (pytest.fail if os.environ.get("CI") else pytest.skip)(missing)
    if os.geteuid() != 0:
        pytest.skip("container-check.sh needs root (podman build, chroot, mounts)")
    if shutil.which("podman") is None and shutil.which("apt-get") is None:
        pytest.skip("neither podman nor apt-get (to install it) is available")
    no_torch = "import importlib.util as u, sys; sys.exit('torch is installed' if u.find_spec('torch') else 0)"
    score = f"python evaluate.py --env {score_env()} --seeds 0 --max-step 100 --json /tmp/result.json"
    script = f'python -c "{no_torch}" && {score} && echo RESULT-JSON && cat /tmp/result.json'
    proc = subprocess.run(
        ["bash", str(CHECK), "--timeout", "900", "--", "sh", "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=2400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "scenario" in proc.stdout and "score" in proc.stdout and "mean" in proc.stdout, proc.stdout[-3000:]
    report = json.loads(proc.stdout.split("RESULT-JSON", 1)[1])
    assert report["env"] == score_env() and report["max_step"] == 100
    assert len(report["episodes"]) == 1 and "mean_score" in report["summary"]
