"""The one place that touches lightsim2grid's private parts: its compiled module and a LightSimBackend's grid model.

The screen (``submission/screen.py``, ``sweep.py``) runs lightsim2grid's ``ScenarioSweepCPP`` on the grid model
(``LSGrid``) of the backend that ``obs.get_simulator()`` holds, as lightsim2grid's own ``ScenarioSweep`` does. Neither
is public API: ``lightsim2grid.lightsim2grid_cpp`` and ``LightSimBackend._grid`` may move in a release. Everything the
screen uses of them is named in :data:`MODULE_NAMES`, :data:`BACKEND_ATTRIBUTES`, :data:`GRID_METHODS` and
:data:`SWEEP_METHODS`; :func:`check` fails with the missing name (``tests/test_lightsim.py`` runs it on the pinned
release), and a screen that cannot be built falls back to simulate with one warning saying why.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

#: from ``lightsim2grid.lightsim2grid_cpp``: the sweep, its topology actions and their element kinds
MODULE_NAMES = ("ScenarioSweepCPP", "TopoAction", "ElementType")
#: of a ``LightSimBackend``: the grid model, its solution and solver settings
BACKEND_ATTRIBUTES = ("_grid", "V", "max_it", "tol", "get_algo_types")
#: of the grid model (``LSGrid``)
GRID_METHODS = ("get_lines", "get_generators")
#: of a ``ScenarioSweepCPP``
SWEEP_METHODS = (
    "change_algorithm", "set_topo_actions", "modify_gen_p", "set_contingency_lines", "set_contingency_trafos",
    "compute", "converged_mask", "get_row_nb_iter", "compute_flows", "get_gen_results",
)  # fmt: skip
#: of a ``TopoAction`` and of ``ElementType``
TOPO_METHODS = ("add_element", "set_line_status")
ELEMENT_KINDS = ("load", "gen", "line_or", "line_ex", "storage")


class LightSimMoved(RuntimeError):
    """A part of lightsim2grid the screen relies on is not where this module expects it."""


def _require(owner: Any, names: tuple[str, ...], where: str) -> None:
    missing = [name for name in names if not hasattr(owner, name)]
    if missing:
        raise LightSimMoved(
            f"{where} has no {', '.join(missing)}: this lightsim2grid release moved it (see {__name__})"
        )


def load() -> SimpleNamespace:
    """lightsim2grid's ``LightSimBackend``, ``Sweep`` (ScenarioSweepCPP), ``TopoAction`` and ``ElementType``; raises
    ImportError when lightsim2grid is missing, :class:`LightSimMoved` when a name moved."""
    import lightsim2grid
    from lightsim2grid import LightSimBackend

    try:
        from lightsim2grid import lightsim2grid_cpp as cpp
    except ImportError as exc:
        raise LightSimMoved(f"lightsim2grid {lightsim2grid.__version__} has no lightsim2grid_cpp module") from exc
    _require(cpp, MODULE_NAMES, "lightsim2grid.lightsim2grid_cpp")
    _require(cpp.TopoAction, TOPO_METHODS, "lightsim2grid_cpp.TopoAction")
    _require(cpp.ElementType, ELEMENT_KINDS, "lightsim2grid_cpp.ElementType")
    _require(cpp.ScenarioSweepCPP, SWEEP_METHODS, "lightsim2grid_cpp.ScenarioSweepCPP")
    return SimpleNamespace(
        LightSimBackend=LightSimBackend,
        Sweep=cpp.ScenarioSweepCPP,
        TopoAction=cpp.TopoAction,
        ElementType=cpp.ElementType,
    )


def grid(backend: Any) -> Any:
    """The grid model a LightSimBackend solves (its private ``_grid``), checked for what the screen reads."""
    _require(backend, BACKEND_ATTRIBUTES, type(backend).__name__)
    model = backend._grid
    _require(model, GRID_METHODS, f"{type(backend).__name__}._grid")
    return model


def check(backend: Any) -> None:
    """Everything the screen uses of lightsim2grid, on a real ``backend``: raises :class:`LightSimMoved` naming
    what is missing."""
    load()
    grid(backend)
