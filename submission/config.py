"""The model folder's config.json: every key the submission reads, its type, range and default, checked at load.

A broken model must fail when ``make_agent`` builds the agent, never silently during an episode. Every problem
is reported in one error that names the file, the key, what was expected and what was found; a key that is not
in :data:`SCHEMA` is an error listing the valid ones (a misspelled key would otherwise be ignored).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ModelError(ValueError):
    """A file of a model folder (config, action table, weights, manifest) is missing or does not fit the grid."""


@dataclass(frozen=True)
class Key:
    """One config key: ``check(value)`` returns None when the value is fine, else what was expected."""

    default: Any
    check: Callable[[Any], str | None]
    doc: str


def _number(low: float, high: float, *, low_open: bool = False, none: bool = False) -> Callable[[Any], str | None]:
    left = "(" if low_open else "["
    expected = f"a number in {left}{low}, {high}]" + (" or null" if none else "")

    def check(value: Any) -> str | None:
        if value is None and none:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return expected
        inside = (low < value if low_open else low <= value) and value <= high
        return None if inside else expected

    return check


def _integer(low: int, high: int, *, none: bool = False) -> Callable[[Any], str | None]:
    expected = f"an integer in [{low}, {high}]" + (" or null" if none else "")

    def check(value: Any) -> str | None:
        if value is None and none:
            return None
        ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
        return None if ok else expected

    return check


def _boolean(value: Any) -> str | None:
    return None if isinstance(value, bool) else "true or false"


def _text(value: Any) -> str | None:
    return None if isinstance(value, str) and value else "a non-empty string"


def _one_of(*choices: str) -> Callable[[Any], str | None]:
    return lambda value: None if value in choices else "one of " + ", ".join(repr(c) for c in choices)


def _list_of(item: Callable[[Any], str | None], what: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if not isinstance(value, list) or not value or any(item(v) for v in value):
            return f"a non-empty list of {what}"
        return None

    return check


_positive_int = _integer(1, 100_000)

#: every key config.json may hold. The grid signature is written by training code.
SCHEMA: dict[str, Key] = {
    "env_name": Key(None, _text, "the environment the model was built on (information only)"),
    "grid_signature": Key(None, _text, "hash of element names and substation layout (signature.py)"),
    "table": Key("actions.json", _text, "the action table's file name in the model folder"),
    "policy": Key("table-order", _one_of("table-order", "learned"), "how the table is ranked"),
    "weights": Key("weights.npz", _text, "the learned policy's file name in the model folder"),
    "features": Key(None, _list_of(_text, "observation attribute names"), "policy inputs, in order"),
    "hidden": Key(None, _list_of(_positive_int, "positive integers"), "hidden layer widths"),
    "k": Key(None, _integer(0, 100_000, none=True), "size of the action set (null: the whole table)"),
    "rho_threshold": Key(0.95, _number(0.0, 10.0), "act when max rho reaches this (0: at every step)"),
    "revert_rho": Key(0.8, _number(0.0, 10.0), "revert topology / unwind redispatch below this max rho"),
    "maintenance_horizon": Key(12, _integer(0, 10_000), "anticipate maintenance due within this many steps"),
    "redispatch": Key(False, _boolean, "shift generation on top of the best topology when it is not enough"),
    "screen": Key(False, _boolean, "rank candidates by a batched power flow before simulating (lightsim2grid)"),
    "confirm": Key(3, _integer(1, 100_000), "screened candidates confirmed by obs.simulate per search"),
    "widen_rho": Key(
        0.0,
        _number(0.0, 10.0, none=True),
        "also the rest of the table while the best leaves max rho >= this (0: at once)",
    ),
    "loss_margin": Key(0.0, _number(0.0, 10.0), "among candidates this close to the best risk, lowest losses win"),
    "revert_loss_margin": Key(
        None, _number(-1e6, 1e6, none=True), "revert only when its screened losses exceed do-nothing's by <= this (MW)"
    ),
    "loss_topology_gain": Key(
        None,
        _number(0.0, 1e6, none=True),
        "screen on, quiet step: play a top-K topology lowering losses >= this (MW); at or above revert_rho, also a "
        "revert, and max rho must not rise, next step nor on the outlook of the next hours",
    ),
    "shift_confirm": Key(
        None, _integer(1, 100_000, none=True), "dispatch running: shifts ranked approximately, this many confirmed"
    ),
    "guard_limit": Key(
        None,
        _number(0.0, 10.0, none=True),
        "attack still to come in its window: shift generation while losing a likely attack line exceeds this max rho",
    ),
    "guard_remedy": Key(
        None,
        _number(0.0, 10.0, none=True),
        "guard: a line's limit min(guard_limit, this + how far the top-K topologies absorb its loss); each shift "
        "weighed by its own flows' attack odds, a ramp kept from the limits",
    ),
    "guard_rho": Key(0.9, _number(0.0, 10.0), "guard shifts keep the grid's own max rho below this"),
    "guard_gain": Key(0.001, _number(0.0, 10.0), "guard shifts lower the expected post-attack excess by at least this"),
    "max_simulate_per_step": Key(None, _integer(1, 100_000, none=True), "obs.simulate calls per step at most"),
    "max_rows_per_step": Key(None, _integer(1, 10_000_000, none=True), "screened rows per step at most"),
    "max_ms_per_step": Key(1000.0, _number(1.0, 60_000.0), "wall-clock budget of one act() in ms (the safety net)"),
}


def validate_config(config: Any, path: Path | str) -> dict:
    """``config`` with defaults filled in, or one :class:`ModelError` listing every problem found."""
    if not isinstance(config, dict):
        raise ModelError(f"{path}: expected a JSON object, found {type(config).__name__}")
    problems = []
    unknown = sorted(set(config) - set(SCHEMA))
    if unknown:
        problems.append(f"unknown key(s) {unknown}; valid keys are {sorted(SCHEMA)}")
    for name in ("grid_signature", "features") if config.get("policy") == "learned" else ("grid_signature",):
        if name not in config:
            problems.append(f"missing key {name!r} ({SCHEMA[name].doc})")
    for name, value in config.items():
        why = SCHEMA[name].check(value) if name in SCHEMA else None
        if why:
            problems.append(f"{name!r} must be {why}; found {value!r}")
    merged = {name: key.default for name, key in SCHEMA.items()} | config
    if problems:
        raise ModelError(f"{path}: " + "; ".join(problems))
    return merged


def reference(shipped: dict[str, dict]) -> str:
    """The config reference as a Markdown table: every key of :data:`SCHEMA`, its default, what it accepts, what
    it does and the value each shipped model folder sets (``shipped``: folder name -> its config.json as written;
    ``·``: the default applies). README.md holds this table (``scripts/config_reference.py`` writes it there)."""

    def show(value: Any) -> str:
        return "null" if value is None else json.dumps(value) if not isinstance(value, list) else f"{len(value)} items"

    names = list(shipped)
    head = ["key", "default", "accepts", "what it does", *(f"`{n}`" for n in names)]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, key in SCHEMA.items():
        accepts = key.check(object()) or ""
        cells = [f"`{name}`", f"`{show(key.default)}`", accepts, key.doc]
        cells += [f"`{show(shipped[n][name])}`" if name in shipped[n] else "·" for n in names]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)
