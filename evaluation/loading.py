"""The submission under test: a package folder or the Codalab zip, imported under a private name."""

from __future__ import annotations

import importlib
import importlib.util
import itertools
import sys
import tempfile
import zipfile
from contextlib import ExitStack
from pathlib import Path
from types import ModuleType
from typing import Any

from .inputs import UserError

_loaded = itertools.count()


def submission_dir(path: str | Path, stack: ExitStack) -> Path:
    """The submission package folder: ``path`` itself, or the ``submission/`` folder of an extracted zip."""
    path = Path(path).resolve()
    if path.is_file() and zipfile.is_zipfile(path):
        root = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sas_submission_")))
        with zipfile.ZipFile(path) as archive:
            archive.extractall(root)
        path = root / "submission"
        if not path.is_dir():
            raise UserError("the zip has no submission/ folder at its root (it should also hold 'metadata')")
    elif (path / "submission" / "__init__.py").is_file():
        path = path / "submission"  # a repository or an unzipped bundle
    if not (path / "__init__.py").is_file():
        raise UserError(f"no submission package at {path} (expected a folder with __init__.py, or a zip)")
    return path


def import_submission(path: Path) -> ModuleType:
    """Import the package in ``path`` under a private name, so it never clashes with an imported ``submission``."""
    name = f"_evaluated_submission_{next(_loaded)}"
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py", submodule_search_locations=[str(path)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise UserError(f"cannot import the submission at {path}: {exc!r}") from exc
    if not callable(getattr(module, "make_agent", None)):
        raise UserError(f"the submission at {path} has no make_agent(env, this_directory_path)")
    return module


def build_agent(module: ModuleType, env: Any, path: Path, k: int | None = None) -> Any:
    """``make_agent(env, path)``, or the loader with K overridden when ``k`` is given."""
    try:
        if k is None:
            return module.make_agent(env, str(path))
        loader = importlib.import_module(f"{module.__name__}.loader")
        model = loader.find_model(env.action_space, path)
        opponent = importlib.import_module(f"{module.__name__}.threat").Opponent.from_env(env)
        return loader.load_agent(env.action_space, model, {"k": k}, parameters=env.parameters, opponent=opponent)
    except ModuleNotFoundError as exc:
        raise UserError(f"--k needs a SAS submission (with loader.py); {path} has none") from exc
    except Exception as exc:
        raise UserError(f"the submission failed to build its agent: {exc}") from exc
