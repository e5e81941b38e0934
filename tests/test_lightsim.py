"""submission/lightsim.py: every private part of lightsim2grid the screen uses is where it expects it, and a moved
one fails loudly, by name (issue 22)."""

from types import SimpleNamespace

import pytest
from helpers import env

from submission import lightsim


def test_the_pinned_lightsim2grid_has_everything_the_screen_uses():
    e = env("l2rpn_case14_sandbox")
    e.reset()
    backend = e.backend  # a loaded LightSimBackend (a simulator's has its grid once ``set_state`` ran)
    lightsim.check(backend)  # raises LightSimMoved naming what is missing
    ls = lightsim.load()
    sweep = ls.Sweep(lightsim.grid(backend))
    assert hasattr(sweep, "compute_gen_results")  # a property set on each sweep
    assert all(hasattr(ls.ElementType, kind) for kind in lightsim.ELEMENT_KINDS)


def test_a_moved_attribute_is_named():
    backend = SimpleNamespace(V=None, max_it=10, tol=1e-8, get_algo_types=lambda: None)  # no _grid
    with pytest.raises(lightsim.LightSimMoved, match="has no _grid"):
        lightsim.grid(backend)
    backend._grid = SimpleNamespace(get_lines=lambda: [])  # no get_generators
    with pytest.raises(lightsim.LightSimMoved, match="get_generators"):
        lightsim.grid(backend)


def test_a_moved_module_name_is_named(monkeypatch):
    from lightsim2grid import lightsim2grid_cpp

    monkeypatch.delattr(lightsim2grid_cpp, "ScenarioSweepCPP")
    with pytest.raises(lightsim.LightSimMoved, match="ScenarioSweepCPP"):
        lightsim.load()
