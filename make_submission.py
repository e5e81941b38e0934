"""Build the Codalab zip of the SAS submission, verify it from a fresh process, and score it.

    python make_submission.py                                  # dist/sas_submission.zip, verified and scored
    python make_submission.py --no-score --env l2rpn_case14_sandbox

The zip holds a root file ``metadata`` (Codalab's format) and the ``submission/`` package without caches.
Verification unzips it into a temporary folder and, in a new Python interpreter whose ``sys.path`` holds that
folder and site-packages but not this repository, imports ``make_agent``, builds the agent on every bundled
grid2op test env the submission has a model for, and plays a few steps. Scoring then runs ``evaluate.py`` on the
zip (by default on the bundled track-1 scenarios) and prints its table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent
DEFAULT_SOURCE = REPO / "submission"
DEFAULT_OUTPUT = REPO / "dist" / "sas_submission.zip"
MAX_ZIP_BYTES = 500 * 1024 * 1024  # Codalab's upload limit
SCORE_ENV = "l2rpn_neurips_2020_track1"
TRACK2 = "l2rpn_neurips_2020_track2"
TRACK2_MIXES = ("x1", "x2.5")  # the mixes of grid2op's bundled track-2 test data
KNOWN_ENVS = ("l2rpn_case14_sandbox", SCORE_ENV, TRACK2)
EXCLUDED_DIRS = {"__pycache__", ".pytest_cache", ".ruff_cache", ".ipynb_checkpoints"}
EXCLUDED_SUFFIXES = {".pyc", ".pyo", ".swp", ".orig", ".rej", ".tmp"}

METADATA = """description: SAS agent (Search with the Action Set, Zhou, Zeng et al., ECML-PKDD 2021) for L2RPN: \
policy top-K of a topology action table, simulate-and-pick search, reconnection and revert rules
"""


class SubmissionError(RuntimeError):
    """The zip could not be built, or the built zip failed a check; the message says which and why."""


# ---- building ------------------------------------------------------------------------------------------------
def is_shipped(rel: Path) -> bool:
    """Whether a file of the package (path relative to the package folder) belongs in the zip."""
    if any(part in EXCLUDED_DIRS for part in rel.parts[:-1]):
        return False
    name = rel.name
    return not (name.startswith(".") or name.endswith("~") or Path(name).suffix in EXCLUDED_SUFFIXES)


def package_files(source: Path) -> list[Path]:
    """The files of the package at ``source`` that ship, sorted, relative to ``source``."""
    if not (source / "__init__.py").is_file():
        raise SubmissionError(f"{source} is not a Python package (no __init__.py)")
    files = (p.relative_to(source) for p in source.rglob("*") if p.is_file())
    return sorted(rel for rel in files if is_shipped(rel))


def build_zip(source: Path, output: Path, max_bytes: int = MAX_ZIP_BYTES) -> list[str]:
    """Write ``metadata`` and ``source`` as ``submission/`` into ``output``; return the archive names."""
    files = package_files(source)
    output.parent.mkdir(parents=True, exist_ok=True)
    names = ["metadata"] + [f"submission/{rel.as_posix()}" for rel in files]
    with zipfile.ZipFile(output, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("metadata", METADATA)
        for rel, name in zip(files, names[1:], strict=True):
            zf.write(source / rel, name)
    size = output.stat().st_size
    if size >= max_bytes:
        output.unlink()
        raise SubmissionError(
            f"the zip would be {size / 2**20:.1f} MB, over Codalab's limit of {max_bytes / 2**20:.0f} MB; "
            f"remove large files from {source} (largest: {largest_file(source, files)})"
        )
    return names


def largest_file(source: Path, files: list[Path]) -> str:
    rel = max(files, key=lambda r: (source / r).stat().st_size)
    return f"{rel} at {(source / rel).stat().st_size / 2**20:.1f} MB"


# ---- which envs the submission supports ------------------------------------------------------------------------
def model_env_names(source: Path) -> list[str]:
    """The ``env_name`` of every model folder under ``source/models`` (folders without config.json are ignored)."""
    names = []
    for config in sorted((source / "models").glob("*/config.json")):
        try:
            env_name = json.loads(config.read_text(encoding="utf-8")).get("env_name")
        except (OSError, json.JSONDecodeError) as exc:
            raise SubmissionError(f"cannot read {config}: {exc}") from exc
        if not env_name:
            raise SubmissionError(f"{config} has no 'env_name'")
        names.append(str(env_name))
    return names


def expand_env(name: str) -> list[str]:
    """Bundled test targets for one env name: track 2 becomes one target per mix (``track2/x1``)."""
    base, _, mix = name.partition("/")
    if base not in KNOWN_ENVS:
        raise SubmissionError(f"unknown env {name!r}; known: {', '.join(KNOWN_ENVS)} (track 2 also as {TRACK2}/MIX)")
    if base != TRACK2:
        return [base]
    if mix and mix not in TRACK2_MIXES:
        raise SubmissionError(f"unknown mix {mix!r} of {TRACK2}; bundled mixes: {', '.join(TRACK2_MIXES)}")
    return [f"{TRACK2}/{m}" for m in ([mix] if mix else TRACK2_MIXES)]


def targets(source: Path, only: str | None) -> list[str]:
    """The envs to verify on: those with a model folder, restricted to ``only`` when given."""
    supported = list(dict.fromkeys(t for name in model_env_names(source) for t in expand_env(name)))
    if not supported:
        raise SubmissionError(f"{source / 'models'} has no model folder with a config.json")
    if only is None:
        return supported
    wanted = expand_env(only)
    missing = [t for t in wanted if t not in supported]
    if missing:
        raise SubmissionError(
            f"the submission has no model for {', '.join(missing)}; it supports {', '.join(supported)}"
        )
    return wanted


# ---- verifying from a fresh interpreter -----------------------------------------------------------------------
#: the program the child runs: a module of this repository run as a script, so that it never imports this repository
#: (``-P``: no script folder on ``sys.path``; PYTHONPATH holds only the unzip folder)
VERIFIER = REPO / "verify_submission.py"


def child_environment(unzip_dir: Path) -> dict[str, str]:
    """The parent's environment with PYTHONPATH set to only the unzip folder and the safe-path mode on."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSTARTUP", "PYTHONHOME")}
    env.update(PYTHONPATH=str(unzip_dir), PYTHONSAFEPATH="1", PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg")
    return env


def verify(zip_path: Path, env_names: list[str], n_steps: int = 5, timeout_s: float = 900) -> list[dict]:
    """Unzip ``zip_path`` and build and step the agent on each env in a fresh, isolated interpreter."""
    with (
        tempfile.TemporaryDirectory(prefix="sas-unzip-") as unzip,
        tempfile.TemporaryDirectory(prefix="sas-cwd-") as cwd,
    ):
        with zipfile.ZipFile(zip_path) as zf:
            zf.extractall(unzip)
        # -P: no script/cwd entry on sys.path; -E is not used because PYTHONPATH must reach the child.
        cmd = [sys.executable, "-P", str(VERIFIER), unzip, str(n_steps), *env_names]
        try:
            proc = subprocess.run(
                cmd, cwd=cwd, env=child_environment(Path(unzip)), capture_output=True, text=True, timeout=timeout_s
            )
        except subprocess.TimeoutExpired as exc:
            raise SubmissionError(f"verification did not finish within {timeout_s:.0f} s") from exc
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("VERIFY-RESULT ")]
    if not lines:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise SubmissionError(
            f"the unzipped submission failed to load in a fresh process (exit {proc.returncode}):\n{tail}"
        )
    results = json.loads(lines[-1].removeprefix("VERIFY-RESULT "))["results"]
    bad = [r for r in results if not r["ok"]]
    if bad or proc.returncode != 0:
        detail = "\n".join(f"  {r['env']}: {r['error']}" for r in bad) or proc.stderr.strip()[-2000:]
        raise SubmissionError(f"verification failed:\n{detail}")
    return results


# ---- scoring ---------------------------------------------------------------------------------------------------
def score(zip_path: Path, env_name: str, seeds: list[str] | None, max_step: int | None, json_out: Path) -> dict:
    """Run ``evaluate.py`` on the zip; its table goes straight to this terminal. Return its JSON output."""
    evaluate = REPO / "evaluate.py"
    if not evaluate.is_file():
        raise SubmissionError(f"{evaluate} not found; run with --no-score to skip scoring")
    base, _, mix = env_name.partition("/")
    cmd = [sys.executable, str(evaluate), "--submission", str(zip_path), "--env", base, "--json", str(json_out)]
    cmd += ["--mix", mix] if mix else []
    cmd += ["--seeds", *seeds] if seeds else []
    cmd += ["--max-step", str(max_step)] if max_step else []
    print(f"scoring: {' '.join(cmd[1:])}", flush=True)
    if subprocess.run(cmd, cwd=REPO).returncode != 0:
        raise SubmissionError("evaluate.py failed (see its output above)")
    return json.loads(json_out.read_text(encoding="utf-8")) if json_out.is_file() else {}


def score_env(env_targets: list[str], only: str | None) -> str:
    """Score on ``--env`` when given, else on track 1 when supported, else on the first supported env."""
    if only is not None:
        return only
    return SCORE_ENV if SCORE_ENV in env_targets else env_targets[0]


# ---- command line ----------------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument(
        "--output",
        type=Path,
        default=DEFAULT_OUTPUT,
        help=f"where to write the zip (default: {DEFAULT_OUTPUT.relative_to(REPO)})",
    )
    p.add_argument(
        "--source",
        type=Path,
        default=DEFAULT_SOURCE,
        help="the package folder to zip as submission/ (default: this repository's submission/)",
    )
    p.add_argument("--no-score", action="store_true", help="build and verify only; do not run evaluate.py")
    p.add_argument(
        "--env",
        default=None,
        help=f"verify and score on this env only: one of {', '.join(KNOWN_ENVS)}, or {TRACK2}/MIX "
        "(default: verify on every env the submission has a model for, score on track 1)",
    )
    p.add_argument(
        "--seeds",
        nargs="+",
        default=None,
        metavar="SEED",
        help="seeds for scoring, passed to evaluate.py: integers and ranges, e.g. 0-9 (default: its own)",
    )
    p.add_argument(
        "--max-step",
        type=int,
        default=None,
        help="cap on steps per scored episode, passed to evaluate.py (default: whole episodes)",
    )
    p.add_argument("--verify-steps", type=int, default=5, help="steps played per env by the verification (default: 5)")
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        help="also write a JSON summary here: zip path, size, files, verification and score",
    )
    args = p.parse_args(argv)
    if args.verify_steps < 1:
        p.error("--verify-steps must be at least 1")
    if args.max_step is not None and args.max_step < 1:
        p.error("--max-step must be at least 1")
    return args


def verify_and_report(output: Path, env_targets: list[str], n_steps: int) -> list[dict]:
    t0 = time.perf_counter()
    print(f"verifying in a fresh process on: {', '.join(env_targets)}", flush=True)
    results = verify(output, env_targets, n_steps=n_steps)
    print(f"{'env':<40} {'agent':<10} {'steps':>5}  {'searched at a critical state':<28}")
    for r in results:
        print(f"{r['env']:<40} {r['agent']:<10} {r['steps']:>5}  {r.get('searched', '?'):<28}  ok")
    print(f"verified in {time.perf_counter() - t0:.1f} s", flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    source, output = args.source.resolve(), args.output.resolve()
    scored = None
    try:
        env_targets = targets(source, args.env)
        names = build_zip(source, output)
        size = output.stat().st_size
        print(f"wrote {output} ({size / 2**20:.2f} MB, {len(names)} files)", flush=True)
        results = verify_and_report(output, env_targets, args.verify_steps)
        if not args.no_score:
            env_name = score_env(env_targets, args.env)
            if args.env is None and env_name != SCORE_ENV:
                print(f"note: the submission has no model for {SCORE_ENV}; scoring on {env_name}", flush=True)
            with tempfile.TemporaryDirectory(prefix="sas-score-") as tmp:
                scored = score(output, env_name, args.seeds, args.max_step, Path(tmp) / "score.json")
    except SubmissionError as exc:
        print(f"make_submission: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        summary = {"zip": str(output), "size_bytes": size, "files": names, "verified": results, "score": scored}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    print(f"submission ready: {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
