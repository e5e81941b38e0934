"""The generator's own environment: chronix2grid in a pinned virtual environment, run as a subprocess (issue 24).

chronix2grid 1.2.0.post1 needs numpy 1.26, pandas 2.0 and pypsa 0.24 (pypsa >= 0.25 removed ``lopf``), which cannot
live beside the project's numpy 2.4: the main environment never imports it. :func:`ensure_venv` builds the venv
from ``requirements-generate.txt`` (every version pinned, the CBC solver included as the ``cbcbox`` wheel) the first
time, and again when that file changes; :func:`run_week` calls the venv's ``chronix2grid`` command for one week of
one scenario with explicit seeds, so that a week is a pure function of (case inputs, start date, seeds).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import venv
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
REQUIREMENTS = REPO / "requirements-generate.txt"
DEFAULT_VENV = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "sas-chronix2grid" / "venv"
STAMP = ".sas-requirements.sha256"  # the hash of the requirements file the venv was built from
PACKAGE_INPUT = ("getting_started", "example", "input")  # inside the chronix2grid package: the shipped case inputs


class GeneratorError(RuntimeError):
    """The generator's environment cannot be built or run (the message says what to do)."""


class DispatchInfeasible(GeneratorError):
    """chronix2grid's economic dispatch found no solution for a week's loads and renewables (its ramps cannot follow
    them: seen on the x2.5 mix in May); another draw of the week's seeds usually has one."""


INFEASIBLE = "OPF failed to find an optimal solution"  # what chronix2grid's dispatch prints before it gives up


def requirements_hash(requirements: Path = REQUIREMENTS) -> str:
    return hashlib.sha256(requirements.read_bytes()).hexdigest()


def venv_python(root: Path) -> Path:
    return root / "bin" / "python"


def is_ready(root: Path, requirements: Path = REQUIREMENTS) -> bool:
    """The venv at ``root`` exists and was built from the current requirements file."""
    stamp = root / STAMP
    return (
        venv_python(root).is_file() and stamp.is_file() and stamp.read_text().strip() == requirements_hash(requirements)
    )


def ensure_venv(root: Path = DEFAULT_VENV, requirements: Path = REQUIREMENTS, log=print) -> Path:
    """The generator venv at ``root``, built (or rebuilt after a change of ``requirements``) when needed."""
    root = Path(root).expanduser().resolve()
    if is_ready(root, requirements):
        return root
    log(f"building the generator's environment in {root} from {requirements.name} (once; a few minutes)")
    if root.exists():
        shutil.rmtree(root)
    venv.EnvBuilder(with_pip=True, clear=True).create(root)
    pip = [str(venv_python(root)), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    # every version is pinned in the file, so no resolution is needed: --no-deps installs exactly that set
    done = subprocess.run([*pip, "--no-deps", "-r", str(requirements)], capture_output=True, text=True)
    if done.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        raise GeneratorError(f"pip could not install {requirements}:\n{done.stderr[-3000:]}")
    (root / STAMP).write_text(requirements_hash(requirements) + "\n")
    log(f"generator environment ready: {root}")
    return root


def find_solver(root: Path) -> Path:
    """The CBC binary the dispatch needs: the venv's own (``cbcbox``), else one on PATH (Debian's coinor-cbc)."""
    own = Path(root) / "bin" / "cbc"
    found = own if own.is_file() else shutil.which("cbc")
    if found is None:
        raise GeneratorError(
            f"no CBC solver: neither {own} nor 'cbc' on PATH. chronix2grid's dispatch needs it: "
            f"'{venv_python(Path(root))} -m pip install cbcbox' or 'apt-get install coinor-cbc'"
        )
    return Path(found)


def package_input(root: Path) -> Path:
    """The case inputs shipped inside the venv's chronix2grid package (the track-2 grid and the patterns)."""
    code = "import chronix2grid, os; print(os.path.dirname(chronix2grid.__file__))"
    done = subprocess.run([str(venv_python(root)), "-c", code], capture_output=True, text=True)
    if done.returncode != 0:
        raise GeneratorError(f"chronix2grid does not import in {root}: {done.stderr[-2000:]}")
    return Path(done.stdout.strip()).joinpath(*PACKAGE_INPUT)


def versions(root: Path) -> dict[str, str]:
    """The versions of the packages that make a week, for the MANIFEST."""
    code = (
        "import importlib.metadata as m, json; "
        "print(json.dumps({p: m.version(p) for p in ('chronix2grid', 'numpy', 'pandas', 'pypsa', 'pyomo', 'cbcbox')}))"
    )
    done = subprocess.run([str(venv_python(root)), "-c", code], capture_output=True, text=True, check=True)
    import json

    return json.loads(done.stdout)


def run_week(root: Path, inputs: Path, case: str, start: str, seeds: dict[str, int], out: Path, log: Path) -> Path:
    """One week of one scenario of ``case`` (a folder of ``inputs/generation``) from ``start``, written under ``out``;
    returns the scenario folder. chronix2grid's console output goes to ``log``."""
    cmd = [
        str(Path(root) / "bin" / "chronix2grid"), "--case", case, "--mode", "LRT", "--weeks", "1", "--by-n-weeks", "1",
        "--n_scenarios", "1", "--start-date", start, "--input-folder", str(inputs), "--output-folder", str(out),
        "--seed-for-loads", str(seeds["loads"]), "--seed-for-res", str(seeds["renewables"]),
        "--seed-for-dispatch", str(seeds["dispatch"]), "--ignore-warnings", "--nb_core", "1",
    ]  # fmt: skip
    env = {**os.environ, "PATH": f"{Path(root) / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"}
    env["PYTHONHASHSEED"] = "0"
    with open(log, "w") as handle:
        done = subprocess.run(cmd, stdout=handle, stderr=subprocess.STDOUT, env=env, cwd=str(out.parent))
    scenario = out / "generation" / case / start / "Scenario_0"
    if done.returncode != 0 or not (scenario / "prod_p.csv.bz2").is_file():
        text = Path(log).read_text() if Path(log).is_file() else ""
        tail = text[-2000:]
        if INFEASIBLE in text:
            raise DispatchInfeasible(f"chronix2grid's dispatch is infeasible on {case} from {start} (log {log})")
        raise GeneratorError(f"chronix2grid failed on {case} from {start} (exit {done.returncode}; log {log}):\n{tail}")
    return scenario
